import { AnimationClip, Bone, Group, Quaternion, QuaternionKeyframeTrack, Scene, VectorKeyframeTrack } from 'three';
import { toQuaternion } from './api';
import { GLTFExporter } from 'three/addons/exporters/GLTFExporter.js';
import type { Info, Motion } from './state';

/**
 * The generated motion as glTF 2.0 (GLB): the skeleton as a bone hierarchy (rest offsets as
 * translations) animated by one clip, root translation plus every joint's local rotation.
 */
export async function motionToGlb(info: Info, motion: Motion): Promise<ArrayBuffer> {
  const scene = new Scene();
  const rig = new Group();
  rig.name = 'Betweener';
  const bones = info.joints.map((name, j) => {
    const bone = new Bone();
    bone.name = name;
    bone.position.set(...info.offsets[j]);
    return bone;
  });
  bones.forEach((bone, j) => (info.parents[j] < 0 ? rig : bones[info.parents[j]]).add(bone));
  scene.add(rig);

  const T = motion.positions.length;
  const times = Float32Array.from({ length: T }, (_, t) => t / motion.fps);
  const tracks = [];
  const root = bones[info.parents.indexOf(-1)];
  root.position.set(...motion.root_positions[0]);
  tracks.push(new VectorKeyframeTrack(`${root.name}.position`, times, motion.root_positions.flat()));
  const q = new Quaternion();
  info.joints.forEach((name, j) => {
    const values = new Float32Array(T * 4);
    for (let t = 0; t < T; t++) toQuaternion(motion.rotations[t][j], q).toArray(values, t * 4);
    tracks.push(new QuaternionKeyframeTrack(`${name}.quaternion`, times, values));
  });
  const clip = new AnimationClip('shot', (T - 1) / motion.fps, tracks);
  const result = await new GLTFExporter().parseAsync(scene, { binary: true, animations: [clip] });
  if (!(result instanceof ArrayBuffer)) throw new Error('GLB export: the exporter returned JSON, not binary');
  return result;
}
