"""The local server: REST and WebSocket access to the rig, for the web editor and the Blender add-on."""
