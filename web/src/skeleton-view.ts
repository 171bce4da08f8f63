import {
  Color, CylinderGeometry, DynamicDrawUsage, Group, InstancedMesh, Matrix4, MeshStandardMaterial, Quaternion, SphereGeometry, Vector3,
} from 'three';
import type { Info } from './state';

const UP = new Vector3(0, 1, 0);
const BONE_RADIUS = 0.016;
const JOINT_RADIUS = 0.026;

/**
 * A shaded skeleton: a sphere per joint and a cylinder per bone (capsules, together), as two
 * instanced meshes, since software WebGL pays per draw call.
 */
export class SkeletonView {
  readonly group = new Group();
  private readonly joints: InstancedMesh;
  private readonly bones: InstancedMesh;
  private readonly base: Color;

  constructor(private readonly info: Info, colour: number, opacity = 1) {
    const transparent = opacity < 1;
    this.base = new Color(colour);
    const material = new MeshStandardMaterial({ roughness: 0.55, metalness: 0.05, transparent, opacity, depthWrite: !transparent });
    // unit height, base at the origin: a bone is placed at its parent and scaled to its length
    const cylinder = new CylinderGeometry(BONE_RADIUS, BONE_RADIUS, 1, 8, 1, true).translate(0, 0.5, 0);
    const J = info.joints.length;
    this.joints = new InstancedMesh(new SphereGeometry(JOINT_RADIUS, transparent ? 8 : 12, transparent ? 5 : 8), material, J);
    this.bones = new InstancedMesh(cylinder, material, Math.max(1, info.parents.filter((p) => p >= 0).length));
    for (const mesh of [this.joints, this.bones]) {
      mesh.instanceMatrix.setUsage(DynamicDrawUsage);
      mesh.frustumCulled = false;
      for (let i = 0; i < mesh.count; i++) mesh.setColorAt(i, this.base);
      this.group.add(mesh);
    }
    if (transparent) this.group.renderOrder = 1;
  }

  setPose(positions: Vector3[]): void {
    const direction = new Vector3();
    const q = new Quaternion();
    const m = new Matrix4();
    const scale = new Vector3();
    let b = 0;
    positions.forEach((p, j) => {
      this.joints.setMatrixAt(j, m.makeTranslation(p.x, p.y, p.z));
      const parent = this.info.parents[j];
      if (parent < 0) return;
      direction.subVectors(p, positions[parent]);
      const length = direction.length();
      q.setFromUnitVectors(UP, length > 1e-9 ? direction.divideScalar(length) : UP);
      this.bones.setMatrixAt(b++, m.compose(positions[parent], q, scale.set(1, Math.max(length, 1e-6), 1)));
    });
    this.joints.instanceMatrix.needsUpdate = true;
    this.bones.instanceMatrix.needsUpdate = true;
  }

  /** Colour a joint (selection, contact); null gives it the skeleton's colour back. */
  setJointColour(j: number, colour: Color | null): void {
    this.joints.setColorAt(j, colour ?? this.base);
    this.joints.instanceColor!.needsUpdate = true;
  }
}
