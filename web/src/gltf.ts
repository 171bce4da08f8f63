import {
  AnimationClip, Bone, BufferAttribute, Group, MeshStandardMaterial, Quaternion, QuaternionKeyframeTrack, Scene, Skeleton,
  SkinnedMesh, VectorKeyframeTrack,
} from 'three';
import { toQuaternion } from './api';
import { GLTFExporter } from 'three/addons/exporters/GLTFExporter.js';
import { forwardKinematics } from './kinematics';
import { SkeletonView } from './skeleton-view';
import type { Info, Motion } from './state';

/**
 * The skeleton's capsules (as drawn in the viewport) in the rest pose, skinned rigidly to `bones`:
 * with it, the GLB is a character that Blender and other tools import as an armature with a mesh,
 * not a tree of empties.
 */
function skinnedCapsules(info: Info, rig: Group, bones: Bone[]): SkinnedMesh {
  const root = info.parents.indexOf(-1);
  const rest = forwardKinematics(info, info.offsets[root], info.joints.map(() => new Quaternion()));
  const view = new SkeletonView(info, 0xc9ced6);
  view.setPose(rest.positions);
  const { geometry, joints } = view.skinnable();
  const indices = new Uint16Array(joints.length * 4);
  const weights = new Float32Array(joints.length * 4);
  joints.forEach((j, v) => {
    indices[v * 4] = j;
    weights[v * 4] = 1;
  });
  geometry.setAttribute('skinIndex', new BufferAttribute(indices, 4));
  geometry.setAttribute('skinWeight', new BufferAttribute(weights, 4));
  const mesh = new SkinnedMesh(geometry, new MeshStandardMaterial({ color: 0xc9ced6, roughness: 0.55 }));
  mesh.name = 'Body';
  rig.add(mesh);
  rig.updateMatrixWorld(true); // the bones at rest: the bind pose the vertices were placed in
  mesh.bind(new Skeleton(bones));
  return mesh;
}

/**
 * The generated motion as glTF 2.0 (GLB): the skeleton as a bone hierarchy (rest offsets as
 * translations) with its capsules skinned to it, animated by one clip, root translation plus
 * every joint's local rotation.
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
  skinnedCapsules(info, rig, bones);

  const T = motion.positions.length;
  const times = Float32Array.from({ length: T }, (_, t) => t / motion.fps);
  const tracks = [];
  const root = bones[info.parents.indexOf(-1)];
  root.position.set(...motion.root_positions[0]);
  // tracks name their bones by uuid: a character's bone names may hold what three.js's track names reserve (mixamorig:Hips)
  tracks.push(new VectorKeyframeTrack(`${root.uuid}.position`, times, motion.root_positions.flat()));
  const q = new Quaternion();
  bones.forEach((bone, j) => {
    const values = new Float32Array(T * 4);
    for (let t = 0; t < T; t++) toQuaternion(motion.rotations[t][j], q).toArray(values, t * 4);
    tracks.push(new QuaternionKeyframeTrack(`${bone.uuid}.quaternion`, times, values));
  });
  const clip = new AnimationClip('shot', (T - 1) / motion.fps, tracks);
  const result = await new GLTFExporter().parseAsync(scene, { binary: true, animations: [clip] });
  if (!(result instanceof ArrayBuffer)) throw new Error('GLB export: the exporter returned JSON, not binary');
  return result;
}
