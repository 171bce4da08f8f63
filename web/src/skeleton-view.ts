import {
  Color, CylinderGeometry, Group, Mesh, MeshStandardMaterial, Quaternion, SphereGeometry, Vector3,
} from 'three';
import type { Info } from './state';

const UP = new Vector3(0, 1, 0);
const BONE_RADIUS = 0.016;
const JOINT_RADIUS = 0.026;

/** A shaded skeleton: a sphere per joint and a cylinder per bone (capsules, together). */
export class SkeletonView {
  readonly group = new Group();
  private readonly joints: Mesh[] = [];
  private readonly bones: (Mesh | null)[] = [];
  private readonly jointMaterials: MeshStandardMaterial[];

  constructor(private readonly info: Info, colour: number, opacity = 1) {
    const transparent = opacity < 1;
    const boneMaterial = new MeshStandardMaterial({ color: colour, roughness: 0.55, metalness: 0.05, transparent, opacity, depthWrite: !transparent });
    const sphere = new SphereGeometry(JOINT_RADIUS, 16, 12);
    // unit height, base at the origin: a bone is placed at its parent and scaled to its length
    const cylinder = new CylinderGeometry(BONE_RADIUS, BONE_RADIUS, 1, 12).translate(0, 0.5, 0);
    this.jointMaterials = info.joints.map(() => boneMaterial.clone());
    info.joints.forEach((name, j) => {
      const joint = new Mesh(sphere, this.jointMaterials[j]);
      joint.name = name;
      this.joints.push(joint);
      this.group.add(joint);
      if (info.parents[j] >= 0) {
        const bone = new Mesh(cylinder, boneMaterial);
        this.bones.push(bone);
        this.group.add(bone);
      } else this.bones.push(null);
    });
    if (transparent) this.group.renderOrder = 1;
  }

  setPose(positions: Vector3[]): void {
    const direction = new Vector3();
    const q = new Quaternion();
    positions.forEach((p, j) => {
      this.joints[j].position.copy(p);
      const bone = this.bones[j];
      if (!bone) return;
      const parent = positions[this.info.parents[j]];
      direction.subVectors(p, parent);
      const length = direction.length();
      bone.visible = length > 1e-6;
      if (!bone.visible) return;
      bone.position.copy(parent);
      bone.quaternion.copy(q.setFromUnitVectors(UP, direction.divideScalar(length)));
      bone.scale.set(1, length, 1);
    });
  }

  /** Colour joints (selection, contacts): null gives a joint its own colour back. */
  setJointColour(j: number, colour: Color | null, base: Color): void {
    this.jointMaterials[j].color.copy(colour ?? base);
    this.jointMaterials[j].emissive.copy(colour ?? new Color(0)).multiplyScalar(colour ? 0.25 : 0);
  }

  jointPosition(j: number): Vector3 {
    return this.joints[j].position;
  }
}
