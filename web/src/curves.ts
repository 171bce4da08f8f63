import {
  BackSide, BufferAttribute, BufferGeometry, Color, DynamicDrawUsage, Group, InstancedMesh, Line, LineBasicMaterial,
  Matrix4, Mesh, MeshBasicMaterial, MeshStandardMaterial, PerspectiveCamera, SphereGeometry, Vector3,
} from 'three';
import { frames, state, type Vec3 } from './state';

export const SPHERE_RADIUS = 0.014;
const CURRENT_SCALE = 1.7;
const GENERATED = new Color(0x22d3ee);
const CONSTRAINED = new Color(0xf472b6);
const KEYED = new Color(0xffd166);

export interface SphereHit {
  joint: string;
  frame: number;
  position: Vector3;
  /** Distance from the camera, for the drag plane. */
  depth: number;
  pixels: number;
}

class CurveView {
  readonly line: Line;
  spheres: InstancedMesh;
  readonly outline: Mesh;
  constructor(readonly group: Group, private readonly geometry: SphereGeometry, private readonly material: MeshStandardMaterial) {
    this.line = new Line(new BufferGeometry(), new LineBasicMaterial({ color: 0x5fb7c9, transparent: true, opacity: 0.7 }));
    this.spheres = this.makeSpheres(1);
    this.outline = new Mesh(geometry, new MeshBasicMaterial({ color: 0xffffff, side: BackSide }));
    this.outline.scale.setScalar(CURRENT_SCALE * 1.35);
    group.add(this.line, this.outline);
  }

  private makeSpheres(count: number): InstancedMesh {
    const mesh = new InstancedMesh(this.geometry, this.material, count);
    mesh.instanceMatrix.setUsage(DynamicDrawUsage);
    mesh.frustumCulled = false;
    this.group.add(mesh);
    return mesh;
  }

  update(positions: Vector3[], colours: Color[], current: number): void {
    const n = positions.length;
    if (this.spheres.count !== n) {
      this.group.remove(this.spheres);
      this.spheres.dispose();
      this.spheres = this.makeSpheres(Math.max(1, n));
      this.spheres.count = n;
    }
    const m = new Matrix4();
    const flat = new Float32Array(n * 3);
    for (let f = 0; f < n; f++) {
      const s = f === current ? CURRENT_SCALE : 1;
      m.makeScale(s, s, s).setPosition(positions[f]);
      this.spheres.setMatrixAt(f, m);
      this.spheres.setColorAt(f, colours[f]);
      positions[f].toArray(flat, f * 3);
    }
    this.spheres.instanceMatrix.needsUpdate = true;
    if (this.spheres.instanceColor) this.spheres.instanceColor.needsUpdate = true;
    this.line.geometry.setAttribute('position', new BufferAttribute(flat, 3));
    this.line.geometry.computeBoundingSphere();
    this.outline.visible = current >= 0 && current < n;
    if (this.outline.visible) this.outline.position.copy(positions[current]);
  }

  dispose(): void {
    this.group.removeFromParent();
    this.spheres.dispose();
    this.line.geometry.dispose();
  }
}

/** The neural motion curves in the viewport: a line and a sphere per frame for each shown joint. */
export class CurvesView {
  readonly group = new Group();
  private readonly views = new Map<string, CurveView>();
  private readonly geometry = new SphereGeometry(SPHERE_RADIUS, 16, 12);
  private readonly material = new MeshStandardMaterial({ roughness: 0.4, metalness: 0.0 });
  /** The sphere centres as last drawn, per joint, for picking and the test hook. */
  private readonly drawn = new Map<string, Vector3[]>();

  update(): void {
    for (const [joint, view] of this.views) {
      if (!state.curveJoints.includes(joint) || !state.curves[joint]) {
        view.dispose();
        this.views.delete(joint);
        this.drawn.delete(joint);
      }
    }
    const n = frames();
    for (const joint of state.curveJoints) {
      const curve = state.curves[joint];
      if (!curve) continue;
      let view = this.views.get(joint);
      if (!view) {
        const group = new Group();
        this.group.add(group);
        view = new CurveView(group, this.geometry, this.material);
        this.views.set(joint, view);
      }
      const count = Math.min(n, curve.positions.length);
      const positions: Vector3[] = [];
      const colours: Color[] = [];
      const constrained = new Set([...curve.constrained.position, ...curve.constrained.rotation]);
      const keyed = new Set(curve.keyframes);
      const held = state.preview.sphere;
      for (let f = 0; f < count; f++) {
        const p: Vec3 = held && held.joint === joint && held.frame === f ? held.position : curve.positions[f];
        positions.push(new Vector3(...p));
        const isHeld = held && held.joint === joint && held.frame === f;
        colours.push(keyed.has(f) ? KEYED : constrained.has(f) || isHeld ? CONSTRAINED : GENERATED);
      }
      view.update(positions, colours, state.frame);
      this.drawn.set(joint, positions);
    }
  }

  /** Every sphere within a few pixels of (x, y) (canvas pixels), nearest the current frame first. */
  pick(x: number, y: number, camera: PerspectiveCamera, width: number, height: number): SphereHit[] {
    const hits: SphereHit[] = [];
    const v = new Vector3();
    const focal = height / 2 / Math.tan((camera.fov * Math.PI) / 360);
    for (const [joint, positions] of this.drawn) {
      positions.forEach((p, frame) => {
        const depth = v.copy(p).applyMatrix4(camera.matrixWorldInverse).z * -1;
        if (depth <= camera.near) return;
        v.copy(p).project(camera);
        const sx = ((v.x + 1) / 2) * width;
        const sy = ((1 - v.y) / 2) * height;
        const radius = (SPHERE_RADIUS * (frame === state.frame ? CURRENT_SCALE : 1) * focal) / depth;
        const pixels = Math.hypot(sx - x, sy - y);
        if (pixels <= Math.max(radius, 5) + 2) hits.push({ joint, frame, position: p.clone(), depth, pixels });
      });
    }
    return hits.sort((a, b) => Math.abs(a.frame - state.frame) - Math.abs(b.frame - state.frame) || a.pixels - b.pixels);
  }

  /** Where a sphere is drawn, in canvas pixels (null when not shown or behind the camera). */
  screenOf(joint: string, frame: number, camera: PerspectiveCamera, width: number, height: number): { x: number; y: number } | null {
    const p = this.drawn.get(joint)?.[frame];
    if (!p) return null;
    const v = p.clone().project(camera);
    if (v.z > 1) return null;
    return { x: ((v.x + 1) / 2) * width, y: ((1 - v.y) / 2) * height };
  }

  position(joint: string, frame: number): Vector3 | null {
    return this.drawn.get(joint)?.[frame]?.clone() ?? null;
  }
}
