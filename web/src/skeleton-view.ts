import {
  BufferAttribute, BufferGeometry, Color, CylinderGeometry, DynamicDrawUsage, Group, Mesh, MeshLambertMaterial, Quaternion,
  SphereGeometry, Vector3,
} from 'three';
import type { Info } from './state';

const UP = new Vector3(0, 1, 0);
const BONE_RADIUS = 0.016;
const JOINT_RADIUS = 0.026;

/** A template shape's vertex positions, normals and triangle indices. */
interface Shape {
  positions: ArrayLike<number>;
  normals: ArrayLike<number>;
  index: ArrayLike<number>;
}

function shapeOf(geometry: BufferGeometry): Shape {
  const shape = {
    positions: geometry.getAttribute('position').array,
    normals: geometry.getAttribute('normal').array,
    index: geometry.getIndex()!.array,
  };
  geometry.dispose();
  return shape;
}

/**
 * A shaded skeleton: a sphere per joint and a cylinder per bone (capsules, together), merged into
 * one mesh whose vertices are rewritten for each pose. On software WebGL (SwiftShader, where the
 * browser tests and machines without a GPU draw) an instanced draw cost about as much as all of
 * these vertices, and the standard material's specular a third of the frame at full size; a
 * skeleton shows no gloss, so it is Lambert-shaded.
 */
export class SkeletonView {
  readonly group = new Group();
  private readonly mesh: Mesh;
  private readonly sphere: Shape;
  private readonly cylinder: Shape;
  /** Vertices of one joint's sphere and of one bone's cylinder: the mesh holds every sphere, then every bone. */
  private readonly sv: number;
  private readonly cv: number;
  private readonly base: Color;

  constructor(private readonly info: Info, colour: number, opacity = 1) {
    const transparent = opacity < 1;
    this.base = new Color(colour);
    this.sphere = shapeOf(new SphereGeometry(JOINT_RADIUS, transparent ? 8 : 10, transparent ? 5 : 6));
    // unit height, base at the origin: a bone is placed at its parent and scaled to its length
    this.cylinder = shapeOf(new CylinderGeometry(BONE_RADIUS, BONE_RADIUS, 1, 8, 1, true).translate(0, 0.5, 0));
    const J = info.joints.length;
    const B = info.parents.filter((p) => p >= 0).length;
    const sv = (this.sv = this.sphere.positions.length / 3);
    const cv = (this.cv = this.cylinder.positions.length / 3);
    const boneStart = J * sv;
    const vertices = boneStart + B * cv;

    const index: number[] = [];
    for (let j = 0; j < J; j++) for (const i of Array.from(this.sphere.index)) index.push(j * sv + i);
    for (let b = 0; b < B; b++) for (const i of Array.from(this.cylinder.index)) index.push(boneStart + b * cv + i);
    const geometry = new BufferGeometry();
    geometry.setIndex(index);
    for (const name of ['position', 'normal']) {
      geometry.setAttribute(name, new BufferAttribute(new Float32Array(vertices * 3), 3).setUsage(DynamicDrawUsage));
    }
    const colours = new Float32Array(vertices * 3);
    for (let v = 0; v < vertices; v++) this.base.toArray(colours, v * 3);
    geometry.setAttribute('color', new BufferAttribute(colours, 3).setUsage(DynamicDrawUsage));
    // sphere normals do not change with the pose
    const normals = geometry.getAttribute('normal').array as Float32Array;
    for (let j = 0; j < J; j++) normals.set(this.sphere.normals, j * sv * 3);

    const material = new MeshLambertMaterial({ vertexColors: true, transparent, opacity, depthWrite: !transparent });
    this.mesh = new Mesh(geometry, material);
    this.mesh.frustumCulled = false;
    this.group.add(this.mesh);
    if (transparent) this.group.renderOrder = 1;
  }

  setPose(positions: Vector3[]): void {
    const geometry = this.mesh.geometry;
    const out = geometry.getAttribute('position').array as Float32Array;
    const normals = geometry.getAttribute('normal').array as Float32Array;
    const { sphere, cylinder } = this;
    const direction = new Vector3();
    const q = new Quaternion();
    let o = 0;
    for (const p of positions) {
      for (let i = 0; i < sphere.positions.length; i += 3) {
        out[o++] = sphere.positions[i] + p.x;
        out[o++] = sphere.positions[i + 1] + p.y;
        out[o++] = sphere.positions[i + 2] + p.z;
      }
    }
    positions.forEach((p, j) => {
      const parent = this.info.parents[j];
      if (parent < 0) return;
      const from = positions[parent];
      direction.subVectors(p, from);
      const length = Math.max(direction.length(), 1e-6);
      q.setFromUnitVectors(UP, length > 1e-6 ? direction.divideScalar(length) : UP);
      // the turn as a matrix, applied by hand: this loop runs for every vertex of every bone of
      // every skeleton drawn, each frame of a drag (Vector3 calls here were a tenth of the page's time)
      const { x, y, z, w } = q;
      const r00 = 1 - 2 * (y * y + z * z), r01 = 2 * (x * y - z * w), r02 = 2 * (x * z + y * w);
      const r10 = 2 * (x * y + z * w), r11 = 1 - 2 * (x * x + z * z), r12 = 2 * (y * z - x * w);
      const r20 = 2 * (x * z - y * w), r21 = 2 * (y * z + x * w), r22 = 1 - 2 * (x * x + y * y);
      const cp = cylinder.positions, cn = cylinder.normals;
      for (let i = 0; i < cp.length; i += 3) {
        // the cylinder's normals are radial, so stretching it along its axis leaves them as they are
        const nx = cn[i], ny = cn[i + 1], nz = cn[i + 2];
        normals[o] = r00 * nx + r01 * ny + r02 * nz;
        normals[o + 1] = r10 * nx + r11 * ny + r12 * nz;
        normals[o + 2] = r20 * nx + r21 * ny + r22 * nz;
        const px = cp[i], py = cp[i + 1] * length, pz = cp[i + 2];
        out[o] = r00 * px + r01 * py + r02 * pz + from.x;
        out[o + 1] = r10 * px + r11 * py + r12 * pz + from.y;
        out[o + 2] = r20 * px + r21 * py + r22 * pz + from.z;
        o += 3;
      }
    });
    geometry.getAttribute('position').needsUpdate = true;
    geometry.getAttribute('normal').needsUpdate = true;
  }

  /**
   * The mesh's triangles in the pose last set, and the joint each vertex follows: a sphere its
   * own joint, a bone its parent's (the child sits at a fixed offset in the parent's frame), for
   * a skin bound to the skeleton (gltf.ts).
   */
  skinnable(): { geometry: BufferGeometry; joints: Uint16Array } {
    const geometry = this.mesh.geometry.clone();
    geometry.deleteAttribute('color');
    const { sv, cv } = this;
    const joints = new Uint16Array(geometry.getAttribute('position').count);
    this.info.joints.forEach((_, j) => joints.fill(j, j * sv, (j + 1) * sv));
    let v = this.info.joints.length * sv;
    for (const parent of this.info.parents) {
      if (parent < 0) continue;
      joints.fill(parent, v, v + cv);
      v += cv;
    }
    return { geometry, joints };
  }

  /** Colour a joint (selection, contact); null gives it the skeleton's colour back. */
  setJointColour(j: number, colour: Color | null): void {
    const colours = this.mesh.geometry.getAttribute('color') as BufferAttribute;
    const c = colour ?? this.base;
    const { sv } = this;
    const array = colours.array as Float32Array;
    const first = j * sv * 3;
    // the colours are stored in float32: compared as such, an unchanged joint costs no upload
    if (array[first] === Math.fround(c.r) && array[first + 1] === Math.fround(c.g) && array[first + 2] === Math.fround(c.b)) return;
    for (let v = j * sv; v < (j + 1) * sv; v++) c.toArray(array, v * 3);
    colours.needsUpdate = true;
  }
}
