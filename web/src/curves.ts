import {
  BufferAttribute, BufferGeometry, Color, Group, LineBasicMaterial, LineSegments, PerspectiveCamera, Points, ShaderMaterial, Vector3,
} from 'three';
import { frames, state } from './state';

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

/** A drawing buffer of `size` floats per vertex that grows to what is drawn. */
function attribute(geometry: BufferGeometry, name: string, size: number, count: number): BufferAttribute {
  let a = geometry.getAttribute(name) as BufferAttribute | undefined;
  if (!a || a.count < count) {
    geometry.dispose(); // frees the old buffers on the GPU; the geometry uploads its buffers anew when next drawn
    a = new BufferAttribute(new Float32Array(Math.max(count, 2 * (a?.count ?? 0)) * size), size);
    geometry.setAttribute(name, a);
  }
  a.needsUpdate = true;
  return a;
}

/**
 * The neural motion curves in the viewport: a line and a sphere per frame for each shown joint,
 * all of them in two draws (software WebGL, with no GPU, pays per draw and per vertex). The
 * spheres are point sprites shaded as spheres: one vertex each instead of hundreds of triangles.
 */
export class CurvesView {
  readonly group = new Group();
  private readonly lines = new LineSegments(new BufferGeometry(), new LineBasicMaterial({ color: 0x5fb7c9, transparent: true, opacity: 0.7 }));
  private readonly spheres: Points;
  private readonly material = new ShaderMaterial({
    vertexShader: SPHERE_VERTEX,
    fragmentShader: SPHERE_FRAGMENT,
    uniforms: { pixelsPerUnit: { value: 500 } },
    // handles stay visible (and, as picking ignores depth, grabbable) through the body
    depthTest: false,
  });
  /** The sphere centres as last drawn, per joint, for picking and the test hook. */
  private readonly drawn = new Map<string, Vector3[]>();

  constructor() {
    this.spheres = new Points(new BufferGeometry(), this.material);
    this.spheres.renderOrder = 2;
    for (const o of [this.lines, this.spheres]) o.frustumCulled = false;
    this.group.add(this.lines, this.spheres);
  }

  /** Sprite sizes follow the drawing buffer: its height in pixels over the view's height at unit distance. */
  setViewport(bufferHeight: number, camera: PerspectiveCamera): void {
    this.material.uniforms.pixelsPerUnit.value = bufferHeight / 2 / Math.tan((camera.fov * Math.PI) / 360);
  }

  update(): void {
    this.drawn.clear();
    const n = frames();
    const held = state.preview.sphere;
    for (const joint of state.curveJoints) {
      const curve = state.curves[joint];
      if (!curve) continue;
      const positions: Vector3[] = [];
      for (let f = 0; f < Math.min(n, curve.positions.length); f++) {
        positions.push(new Vector3(...(held && held.joint === joint && held.frame === f ? held.position : curve.positions[f])));
      }
      this.drawn.set(joint, positions);
    }
    const count = [...this.drawn.values()].reduce((sum, p) => sum + p.length, 0);
    const spheres = this.spheres.geometry;
    const centre = attribute(spheres, 'position', 3, count);
    const tint = attribute(spheres, 'tint', 3, count);
    const radius = attribute(spheres, 'radius', 1, count);
    const ring = attribute(spheres, 'ring', 1, count);
    const ends = attribute(this.lines.geometry, 'position', 3, 2 * count);
    let v = 0;
    let e = 0;
    for (const [joint, positions] of this.drawn) {
      const curve = state.curves[joint]!;
      const constrained = new Set([...curve.constrained.position, ...curve.constrained.rotation]);
      const keyed = new Set(curve.keyframes);
      positions.forEach((p, f) => {
        const isHeld = held && held.joint === joint && held.frame === f;
        const colour = keyed.has(f) ? KEYED : constrained.has(f) || isHeld ? CONSTRAINED : GENERATED;
        centre.setXYZ(v, p.x, p.y, p.z);
        tint.setXYZ(v, colour.r, colour.g, colour.b);
        radius.setX(v, SPHERE_RADIUS * (f === state.frame ? CURRENT_SCALE : 1));
        ring.setX(v++, f === state.frame ? 1 : 0);
        if (f === 0) return;
        const q = positions[f - 1];
        ends.setXYZ(e++, q.x, q.y, q.z);
        ends.setXYZ(e++, p.x, p.y, p.z);
      });
    }
    spheres.setDrawRange(0, v);
    this.lines.geometry.setDrawRange(0, e);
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
