import {
  BufferAttribute, BufferGeometry, Color, Group, Line, LineBasicMaterial, PerspectiveCamera, Points, ShaderMaterial, Vector3,
} from 'three';
import { frames, state, type Vec3 } from './state';

const SPHERE_RADIUS = 0.018;
const CURRENT_SCALE = 1.8;
const GENERATED = new Color(0x22d3ee);
const CONSTRAINED = new Color(0xf472b6);
const KEYED = new Color(0xffd166);

export interface SphereHit {
  joint: string;
  frame: number;
  position: Vector3;
  pixels: number;
}

const SPHERE_VERTEX = /* glsl */ `
  attribute float radius;
  attribute float ring;
  attribute vec3 tint;
  uniform float pixelsPerUnit;
  varying vec3 vTint;
  varying float vRing;
  void main() {
    vec4 view = modelViewMatrix * vec4(position, 1.0);
    gl_Position = projectionMatrix * view;
    gl_PointSize = 2.0 * radius * pixelsPerUnit / -view.z;
    vTint = tint;
    vRing = ring;
  }
`;

const SPHERE_FRAGMENT = /* glsl */ `
  varying vec3 vTint;
  varying float vRing;
  void main() {
    vec2 p = gl_PointCoord * 2.0 - 1.0;
    float r2 = dot(p, p);
    if (r2 > 1.0) discard;
    if (vRing > 0.5 && r2 > 0.62) { gl_FragColor = vec4(1.0); return; }
    vec3 n = vec3(p.x, -p.y, sqrt(1.0 - r2));
    float light = max(dot(n, normalize(vec3(0.35, 0.6, 0.75))), 0.0);
    float shine = pow(max(dot(n, normalize(vec3(0.2, 0.35, 1.0))), 0.0), 24.0);
    gl_FragColor = vec4(vTint * (0.35 + 0.75 * light) + 0.3 * shine, 1.0);
  }
`;

/**
 * One curve: a line through the frames and a sphere per frame. The spheres are point sprites
 * shaded as spheres (one vertex each instead of hundreds of triangles: software WebGL, with no
 * GPU, pays per vertex).
 */
class CurveView {
  readonly line: Line;
  readonly spheres: Points;
  constructor(readonly group: Group, material: ShaderMaterial) {
    this.line = new Line(new BufferGeometry(), new LineBasicMaterial({ color: 0x5fb7c9, transparent: true, opacity: 0.7 }));
    this.spheres = new Points(new BufferGeometry(), material);
    this.spheres.frustumCulled = false;
    this.spheres.renderOrder = 2;
    this.line.frustumCulled = false;
    group.add(this.line, this.spheres);
  }

  update(positions: Vector3[], colours: Color[], current: number): void {
    const n = positions.length;
    let spheres = this.spheres.geometry;
    // the buffers are rewritten in place; only a new shot length makes new ones
    if (spheres.getAttribute('position')?.count !== n) {
      spheres.dispose();
      this.line.geometry.dispose();
      spheres = this.spheres.geometry = new BufferGeometry();
      const flat = new BufferAttribute(new Float32Array(n * 3), 3);
      spheres.setAttribute('position', flat);
      spheres.setAttribute('tint', new BufferAttribute(new Float32Array(n * 3), 3));
      spheres.setAttribute('radius', new BufferAttribute(new Float32Array(n), 1));
      spheres.setAttribute('ring', new BufferAttribute(new Float32Array(n), 1));
      this.line.geometry = new BufferGeometry();
      this.line.geometry.setAttribute('position', flat);
    }
    const flat = spheres.getAttribute('position') as BufferAttribute;
    const tint = spheres.getAttribute('tint') as BufferAttribute;
    const radius = spheres.getAttribute('radius') as BufferAttribute;
    const ring = spheres.getAttribute('ring') as BufferAttribute;
    for (let f = 0; f < n; f++) {
      flat.setXYZ(f, positions[f].x, positions[f].y, positions[f].z);
      tint.setXYZ(f, colours[f].r, colours[f].g, colours[f].b);
      radius.setX(f, SPHERE_RADIUS * (f === current ? CURRENT_SCALE : 1));
      ring.setX(f, f === current ? 1 : 0);
    }
    for (const attribute of [flat, tint, radius, ring]) attribute.needsUpdate = true;
  }

  dispose(): void {
    this.group.removeFromParent();
    this.spheres.geometry.dispose();
    this.line.geometry.dispose();
  }
}

/** The neural motion curves in the viewport: a line and a sphere per frame for each shown joint. */
export class CurvesView {
  readonly group = new Group();
  private readonly views = new Map<string, CurveView>();
  private readonly material = new ShaderMaterial({
    vertexShader: SPHERE_VERTEX,
    fragmentShader: SPHERE_FRAGMENT,
    uniforms: { pixelsPerUnit: { value: 500 } },
    // handles stay visible (and, as picking ignores depth, grabbable) through the body
    depthTest: false,
  });
  /** The sphere centres as last drawn, per joint, for picking and the test hook. */
  private readonly drawn = new Map<string, Vector3[]>();

  /** Sprite sizes follow the drawing buffer: its height in pixels over the view's height at unit distance. */
  setViewport(bufferHeight: number, camera: PerspectiveCamera): void {
    this.material.uniforms.pixelsPerUnit.value = bufferHeight / 2 / Math.tan((camera.fov * Math.PI) / 360);
  }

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
        view = new CurveView(group, this.material);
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

  /** Every sphere within a few pixels of (x, y) (canvas pixels). */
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
        if (pixels <= Math.max(radius, 5) + 2) hits.push({ joint, frame, position: p.clone(), pixels });
      });
    }
    // the current frame's sphere first, then the one nearest the pointer; overlapping spheres
    // (a planted foot) are then in frame order for cycling
    return hits.sort((a, b) => Number(b.frame === state.frame) - Number(a.frame === state.frame)
      || Math.round(a.pixels / 3) - Math.round(b.pixels / 3) || a.frame - b.frame);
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
