import { Matrix4, type Object3D, Quaternion, Vector3 } from 'three';
import { GLTFLoader } from 'three/addons/loaders/GLTFLoader.js';
import { toQuaternion } from './api';
import { animatedGlb } from './gltf';
import type { Motion, Vec3, WireQuat } from './state';

/**
 * A glTF character's own skinned mesh (the file loaded with "Character…"), posed by the motion.
 * The server's character has one joint per skin joint with the file's node rotations as its
 * local rotations (formats/gltf.py), so a joint's local rotation is its node's quaternion; the
 * root's is in the world, with the nodes above the skin (an Armature node, turned and scaled)
 * taken out again here.
 */
export class CharacterMesh {
  /** The file's scene: its nodes, the skinned mesh and the bones. */
  readonly group: Object3D;
  /** The joints it was loaded for (the session's skeleton): it is shown while they are the ones animated. */
  readonly joints: string[];
  private readonly bones: Object3D[];
  /** The world transform of the node holding the skin's root, and the root's own world scale, at rest. */
  private readonly above: Matrix4;
  private readonly rootScale: Vector3;

  /** The SHA-256 by which the server keeps the file (CharacterFile.gltf). */
  readonly digest: string | null;

  private constructor(group: Object3D, joints: string[], bones: Object3D[], digest: string | null) {
    this.group = group;
    this.joints = joints;
    this.digest = digest;
    this.bones = bones;
    group.updateMatrixWorld(true);
    const root = bones[0];
    this.above = root.parent ? root.parent.matrixWorld.clone() : new Matrix4();
    this.rootScale = new Vector3().setFromMatrixScale(root.matrixWorld);
    // the mesh is posed by hand every frame: three.js must not cull it by its rest bounds
    group.traverse((o) => (o.frustumCulled = false));
  }

  /** The mesh of a GLB (`data`) whose skin joints are the nodes `nodes`, in the order of `joints`. */
  static async load(data: ArrayBuffer, nodes: number[], joints: string[], digest: string | null = null): Promise<CharacterMesh> {
    const gltf = await new GLTFLoader().parseAsync(data, '');
    const bones = await Promise.all(nodes.map((n) => gltf.parser.getDependency('node', n) as Promise<Object3D>));
    return new CharacterMesh(gltf.scene, joints, bones, digest);
  }

  /** Pose the bones: local rotations [J] (the root's in the world) and the root's world position. */
  setPose(rotations: WireQuat[], root: Vec3): void {
    const q = new Quaternion();
    this.bones.forEach((bone, j) => {
      if (j > 0) bone.quaternion.copy(toQuaternion(rotations[j], q));
    });
    const world = new Matrix4().compose(new Vector3(...root), toQuaternion(rotations[0], q), this.rootScale);
    new Matrix4().copy(this.above).invert().multiply(world).decompose(this.bones[0].position, this.bones[0].quaternion, this.bones[0].scale);
  }

  /** The bones' world positions as last posed (what the browser tests compare with the motion's joints). */
  jointPositions(): Vec3[] {
    this.group.updateMatrixWorld(true);
    return this.bones.map((bone) => bone.getWorldPosition(new Vector3()).toArray() as Vec3);
  }

  /** The file's scene with its skin, animated by `motion`: one clip, every bone's rotation and the root's translation. */
  async glb(motion: Motion): Promise<ArrayBuffer> {
    const T = motion.rotations.length;
    const rotations = this.bones.map(() => new Float32Array(T * 4));
    const root = new Float32Array(T * 3);
    for (let t = 0; t < T; t++) {
      this.setPose(motion.rotations[t], motion.root_positions[t]);
      this.bones.forEach((bone, j) => bone.quaternion.toArray(rotations[j], t * 4));
      this.bones[0].position.toArray(root, t * 3);
    }
    this.setPose(motion.rotations[0], motion.root_positions[0]);
    return animatedGlb(this.group, this.bones[0], this.bones, motion.fps, root, rotations);
  }
}
