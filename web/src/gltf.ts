import {
  AnimationClip, Bone, BufferAttribute, Group, MeshStandardMaterial, type Object3D, Quaternion, QuaternionKeyframeTrack, Scene,
  Skeleton, SkinnedMesh, VectorKeyframeTrack,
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
  const root = bones[info.parents.indexOf(-1)];
  root.position.set(...motion.root_positions[0]);
  const q = new Quaternion();
  const rotations = bones.map((_, j) => {
    const values = new Float32Array(T * 4);
    for (let t = 0; t < T; t++) toQuaternion(motion.rotations[t][j], q).toArray(values, t * 4);
    return values;
  });
  return animatedGlb(scene, root, bones, motion.fps, Float32Array.from(motion.root_positions.flat()), rotations);
}

/**
 * `scene` as a GLB with one clip, "shot", at `fps`: `root`'s translation per frame (`rootPositions`,
 * [T * 3], in its parent's space) and each of `bones`' local rotation per frame (`rotations`, one
 * [T * 4] x, y, z, w array per bone).
 */
export async function animatedGlb(scene: Object3D, root: Object3D, bones: Object3D[], fps: number,
  rootPositions: Float32Array, rotations: Float32Array[]): Promise<ArrayBuffer> {
  const T = rootPositions.length / 3;
  const times = Float32Array.from({ length: T }, (_, t) => t / fps);
  // tracks name their bones by uuid: a character's bone names may hold what three.js's track names reserve (mixamorig:Hips)
  const tracks = [new VectorKeyframeTrack(`${root.uuid}.position`, times, rootPositions),
    ...bones.map((bone, j) => new QuaternionKeyframeTrack(`${bone.uuid}.quaternion`, times, rotations[j]))];
  const clip = new AnimationClip('shot', (T - 1) / fps, tracks);
  const result = await new GLTFExporter().parseAsync(scene, { binary: true, animations: [clip] });
  if (!(result instanceof ArrayBuffer)) throw new Error('GLB export: the exporter returned JSON, not binary');
  return result;
}
