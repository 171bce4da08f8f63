import {
  AmbientLight, Color, DirectionalLight, GridHelper, HemisphereLight, Object3D, PerspectiveCamera, Plane,
  Raycaster, Scene, Vector2, Vector3, WebGLRenderer,
} from 'three';
import { OrbitControls } from 'three/addons/controls/OrbitControls.js';
import { TransformControls } from 'three/addons/controls/TransformControls.js';
import { fromQuaternion } from './api';
import { CurvesView, type SphereHit } from './curves';
import { twoBoneIk } from './ik';
import { cloneKeyframe, forwardKinematics, keyframeLocals, keyframePose } from './kinematics';
import { edit, endPreview, newDragId, select, setFrame } from './session';
import { signals } from './signals';
import { SkeletonView } from './skeleton-view';
import { frames, jointIndex, keyframeAt, state, type Keyframe, type Vec3 } from './state';

const SELECTED = new Color(0xff9f1c);
const CONTACT = new Color(0x3ddc84);

interface SphereDrag {
  hit: SphereHit;
  plane: Plane;
  offset: Vector3;
  keyframe: Keyframe | null;
  startFrame: number;
  /** Pressed on a skeleton joint rather than on a curve sphere. */
  onJoint: boolean;
  id: string;
  moved: boolean;
  x: number;
  y: number;
}

interface DragCounters {
  kind: string;
  start: number;
  framesDrawn: number;
  motionsReceived: number;
  editsSent: number;
}

/** Whether WebGL runs on the CPU (SwiftShader, llvmpipe): multisampling there costs more than it gives. */
function softwareWebGl(): boolean {
  const gl = document.createElement('canvas').getContext('webgl2');
  if (!gl) return true;
  const info = gl.getExtension('WEBGL_debug_renderer_info');
  const renderer = String(gl.getParameter(info ? info.UNMASKED_RENDERER_WEBGL : gl.RENDERER));
  gl.getExtension('WEBGL_lose_context')?.loseContext();
  return /swiftshader|llvmpipe|software/i.test(renderer);
}

export class Viewport {
  readonly renderer: WebGLRenderer;
  readonly camera = new PerspectiveCamera(40, 1, 0.02, 200);
  private readonly scene = new Scene();
  private readonly controls: OrbitControls;
  private readonly gizmo: TransformControls;
  private readonly proxy = new Object3D();
  private readonly curves = new CurvesView();
  private body: SkeletonView | null = null;
  private ghosts: [SkeletonView, SkeletonView] | null = null;
  private dirty = true;
  private drag: SphereDrag | null = null;
  private counters: DragCounters | null = null;
  private hover: { key: string; hits: SphereHit[] } = { key: '', hits: [] };
  private pointer: { x: number; y: number } | null = null;
  private gizmoDrag: { id: string; base: Keyframe } | null = null;
  private playStart = 0;
  /** Resolution scale while frames follow each other (a drag, playback): adapted to the frame time. */
  private interactiveScale = 1;
  private scale = 1;
  private lastDraw = 0;
  private frameTime = 16;
  private refineTimer = 0;
  private playFrom = 0;
  private framed = false;

  constructor(private readonly container: HTMLElement, private readonly tooltip: HTMLElement) {
    this.renderer = new WebGLRenderer({ antialias: !softwareWebGl(), powerPreference: 'high-performance' });
    this.renderer.setPixelRatio(Math.min(window.devicePixelRatio, 2));
    container.prepend(this.renderer.domElement);
    this.scene.background = new Color(0x2a2d33);
    this.scene.add(new HemisphereLight(0xdfe8ff, 0x30343a, 1.6), new AmbientLight(0xffffff, 0.25));
    const sun = new DirectionalLight(0xffffff, 1.6);
    sun.position.set(3, 6, 4);
    this.scene.add(sun);
    const grid = new GridHelper(20, 40, 0x5a606a, 0x3b4047);
    this.scene.add(grid, this.curves.group, this.proxy);
    this.camera.position.set(2.6, 1.8, 3.2);

    // registered before the controls' own listeners, so a press on a sphere or joint can
    // switch orbiting off before OrbitControls sees it
    const canvas = this.renderer.domElement;
    canvas.addEventListener('pointerdown', (e) => this.onPointerDown(e));
    canvas.addEventListener('pointermove', (e) => this.onPointerMove(e));
    canvas.addEventListener('pointerup', (e) => this.onPointerUp(e));
    canvas.addEventListener('pointerleave', () => {
      this.pointer = null;
      this.showHover([]);
    });
    this.controls = new OrbitControls(this.camera, canvas);
    this.controls.target.set(0, 0.6, 0.5);
    this.controls.enableDamping = false;
    this.controls.addEventListener('change', () => this.invalidate());
    this.gizmo = new TransformControls(this.camera, canvas);
    this.gizmo.setSize(0.8);
    this.scene.add(this.gizmo.getHelper());
    this.gizmo.addEventListener('change', () => this.invalidate());
    this.gizmo.addEventListener('dragging-changed', (e) => {
      this.controls.enabled = !e.value;
    });
    this.gizmo.addEventListener('mouseDown', () => this.onGizmoDown());
    this.gizmo.addEventListener('objectChange', () => this.onGizmoChange());
    this.gizmo.addEventListener('mouseUp', () => this.onGizmoUp());

    new ResizeObserver(() => this.resize()).observe(container);
    this.resize();

    const redraw = () => this.invalidate();
    signals.sessionOpened.add(() => this.rebuild());
    signals.motionChanged.add(() => {
      if (!this.framed) this.frameMotion();
      this.invalidate();
    });
    signals.projectChanged.add(redraw);
    signals.frameChanged.add(() => {
      if (this.pointer) this.updateHover(this.pointer.x, this.pointer.y);
      this.invalidate();
    });
    signals.selectionChanged.add(redraw);
    signals.curveJointsChanged.add(redraw);
    signals.previewChanged.add(redraw);
    signals.playingChanged.add(() => {
      this.playStart = performance.now();
      this.playFrom = state.frame >= frames() - 1 ? 0 : state.frame;
      this.invalidate();
    });
    requestAnimationFrame((t) => this.loop(t));
  }

  invalidate(): void {
    this.dirty = true;
  }

  private rebuild(): void {
    const info = state.info;
    if (!info) return;
    if (!this.body) {
      this.body = new SkeletonView(info, 0xc9ced6);
      this.ghosts = [new SkeletonView(info, 0x4a7dff, 0.22), new SkeletonView(info, 0xff4a5a, 0.22)];
      this.scene.add(this.body.group, this.ghosts[0].group, this.ghosts[1].group);
    }
    this.framed = false;
    this.invalidate();
  }

  /** Aim the camera at the whole shot once per session. */
  private frameMotion(): void {
    const m = state.motion;
    if (!m || !m.positions.length) return;
    const min = new Vector3(Infinity, Infinity, Infinity);
    const max = new Vector3(-Infinity, -Infinity, -Infinity);
    for (const pose of m.positions) for (const p of pose) {
      min.min(new Vector3(...p));
      max.max(new Vector3(...p));
    }
    const centre = min.clone().add(max).multiplyScalar(0.5);
    const size = Math.max(max.clone().sub(min).length(), 1);
    this.controls.target.copy(centre);
    this.camera.position.copy(centre).add(new Vector3(0.75, 0.45, 0.9).normalize().multiplyScalar(size * 1.35));
    this.controls.update();
    this.framed = true;
  }

  private resize(): void {
    const { clientWidth: w, clientHeight: h } = this.container;
    if (!w || !h) return;
    this.renderer.setPixelRatio(Math.min(window.devicePixelRatio, 2) * this.scale);
    this.renderer.setSize(w, h, false);
    this.camera.aspect = w / h;
    this.camera.updateProjectionMatrix();
    this.curves.setViewport(this.renderer.domElement.height, this.camera);
    this.invalidate();
  }

  private loop(time: number): void {
    requestAnimationFrame((t) => this.loop(t));
    if (state.playing && state.motion) {
      const n = frames();
      let f = this.playFrom + Math.floor(((time - this.playStart) / 1000) * (state.info?.fps ?? 30));
      if (f >= n) {
        if (state.loop) {
          this.playFrom = 0;
          this.playStart = time;
          f = 0;
        } else {
          f = n - 1;
          state.playing = false;
          signals.playingChanged.dispatch();
        }
      }
      setFrame(f);
    }
    // while the pointer holds a sphere, a point or the gizmo, every frame is drawn: replies and
    // pointer moves arrive unsynchronised and each should show at the next frame
    if (!this.dirty && !this.drag?.moved && !this.gizmoDrag) return;
    this.dirty = false;
    this.adaptResolution(time);
    this.draw();
    this.renderer.render(this.scene, this.camera);
    state.stats.framesDrawn++;
  }

  /**
   * Software WebGL (no GPU) can take longer than a frame at full size: while frames follow each
   * other the canvas is drawn at a resolution that keeps them near 30 Hz, and once the view is
   * still it is drawn once more at full resolution.
   */
  private adaptResolution(time: number): void {
    const interval = time - this.lastDraw;
    this.lastDraw = time;
    window.clearTimeout(this.refineTimer);
    this.refineTimer = window.setTimeout(() => this.setScale(1), 250);
    if (interval > 250) return;
    this.frameTime = this.frameTime * 0.7 + interval * 0.3;
    if (this.frameTime > 40 && this.interactiveScale > 0.3) this.interactiveScale = Math.max(0.3, this.interactiveScale * 0.8);
    else if (this.frameTime < 24 && this.interactiveScale < 1) this.interactiveScale = Math.min(1, this.interactiveScale * 1.1);
    this.setScale(this.interactiveScale, false);
  }

  private setScale(scale: number, redraw = true): void {
    if (Math.abs(scale - this.scale) < 0.02) return;
    this.scale = scale;
    state.stats.resolutionScale = scale;
    this.resize();
    if (!redraw) this.dirty = false;
  }

  /** The pose shown at the current frame: the pose being edited, or the generated one. */
  private currentPositions(): Vector3[] | null {
    const info = state.info;
    const m = state.motion;
    if (!info || !m) return null;
    const pose = state.preview.pose;
    if (pose && pose.frame === state.frame) return keyframePose(info, pose).positions;
    const frame = m.positions[Math.min(state.frame, m.positions.length - 1)];
    return frame ? frame.map((p) => new Vector3(...p)) : null;
  }

  private draw(): void {
    const info = state.info;
    const m = state.motion;
    if (!info || !m || !this.body || !this.ghosts) return;
    const positions = this.currentPositions();
    if (!positions) return;
    this.body.setPose(positions);
    const contacts = m.contacts[Math.min(state.frame, m.contacts.length - 1)] ?? [];
    info.joints.forEach((name, j) => {
      const foot = info.feet.indexOf(name);
      const colour = name === state.selectedJoint ? SELECTED : foot >= 0 && (contacts[foot] ?? 0) > 0.5 ? CONTACT : null;
      this.body!.setJointColour(j, colour);
    });
    const keys = (state.session?.project.keyframes ?? []).map((k) => k.frame);
    const before = Math.max(-1, ...keys.filter((f) => f < state.frame));
    const after = Math.min(Infinity, ...keys.filter((f) => f > state.frame));
    this.ghosts.forEach((ghost, i) => {
      const f = i === 0 ? before : after;
      ghost.group.visible = Number.isFinite(f) && f >= 0 && f < m.positions.length;
      if (ghost.group.visible) ghost.setPose(m.positions[f].map((p) => new Vector3(...p)));
    });
    this.curves.update();
    this.updateGizmo(positions);
  }

  // ---- keyframe posing with the gizmo ---------------------------------------------------------

  /** The keyframe at the current frame, as being edited if it is. */
  private editedKeyframe(): Keyframe | null {
    const pose = state.preview.pose;
    if (pose && pose.frame === state.frame) return pose;
    return keyframeAt(state.frame) ?? null;
  }

  private updateGizmo(positions: Vector3[]): void {
    if (this.gizmoDrag) return;
    const info = state.info!;
    const key = this.editedKeyframe();
    const joint = state.gizmoMode === 'translate' ? 0 : state.selectedJoint ? jointIndex(state.selectedJoint) : -1;
    if (!key || joint < 0 || this.drag) {
      if (this.gizmo.object) this.gizmo.detach();
      return;
    }
    const pose = forwardKinematics(info, key.root_position, keyframeLocals(info, key));
    this.proxy.position.copy(positions[joint]);
    this.proxy.quaternion.copy(pose.rotations[joint]);
    this.proxy.updateMatrixWorld();
    this.gizmo.setMode(state.gizmoMode);
    this.gizmo.setSpace(state.gizmoMode === 'rotate' ? 'local' : 'world');
    if (this.gizmo.object !== this.proxy) this.gizmo.attach(this.proxy);
  }

  private onGizmoDown(): void {
    const key = this.editedKeyframe();
    if (!key) return;
    this.gizmoDrag = { id: newDragId(), base: cloneKeyframe(key) };
    this.startCounters('gizmo');
  }

  private onGizmoChange(): void {
    const info = state.info;
    const drag = this.gizmoDrag;
    if (!info || !drag) return;
    const key = cloneKeyframe(drag.base);
    if (state.gizmoMode === 'translate') {
      key.root_position = this.proxy.position.toArray() as Vec3;
    } else {
      const j = jointIndex(state.selectedJoint ?? '');
      if (j < 0) return;
      const base = keyframePose(info, drag.base);
      const p = info.parents[j];
      // the gizmo turns the joint's global orientation; the keyframe holds local rotations
      const local = p < 0 ? this.proxy.quaternion.clone() : base.rotations[p].clone().invert().multiply(this.proxy.quaternion);
      key.rotations[info.joints[j]] = fromQuaternion(local.normalize());
    }
    this.sendKeyframe(key, drag.id);
  }

  private onGizmoUp(): void {
    this.gizmoDrag = null;
    this.stopCounters();
    endPreview();
  }

  private sendKeyframe(key: Keyframe, drag: string): void {
    state.preview = { pose: key };
    signals.previewChanged.dispatch();
    edit({ op: 'set_keyframe', frame: key.frame, root_position: key.root_position, rotations: key.rotations, drag });
  }

  // ---- curve spheres and joints under the pointer ------------------------------------------------

  private canvasPoint(e: PointerEvent | MouseEvent): { x: number; y: number } {
    const r = this.renderer.domElement.getBoundingClientRect();
    return { x: e.clientX - r.left, y: e.clientY - r.top };
  }

  private size(): { w: number; h: number } {
    const c = this.renderer.domElement;
    return { w: c.clientWidth, h: c.clientHeight };
  }

  private pick(x: number, y: number): SphereHit[] {
    const { w, h } = this.size();
    this.camera.updateMatrixWorld();
    return this.curves.pick(x, y, this.camera, w, h);
  }

  /** The skeleton joint drawn under (x, y), if any. */
  private pickJoint(x: number, y: number): number {
    const positions = this.currentPositions();
    if (!positions) return -1;
    const { w, h } = this.size();
    let best = -1;
    let bestDistance = 10;
    positions.forEach((p, j) => {
      const v = p.clone().project(this.camera);
      const d = Math.hypot(((v.x + 1) / 2) * w - x, ((1 - v.y) / 2) * h - y);
      if (v.z < 1 && d < bestDistance) {
        best = j;
        bestDistance = d;
      }
    });
    return best;
  }

  /** The sphere a press would take: the current frame's if it is under the pointer. */
  private grabbed(hits: SphereHit[]): SphereHit | null {
    return hits.find((h) => h.frame === state.frame && h.joint === state.selectedJoint)
      ?? hits.find((h) => h.frame === state.frame) ?? hits[0] ?? null;
  }

  private updateHover(x: number, y: number): void {
    const hits = this.pick(x, y);
    const key = hits.map((h) => `${h.joint}:${h.frame}`).sort().join(',');
    // the same spheres keep their order, so cycling walks through all of them
    if (key !== this.hover.key) this.hover = { key, hits };
    else this.hover.hits = this.hover.hits.map((old) => hits.find((h) => h.joint === old.joint && h.frame === old.frame)!);
    this.showHover(this.hover.hits, x, y);
  }

  private showHover(hits: SphereHit[], x = 0, y = 0): void {
    const tip = this.tooltip;
    if (!hits.length || this.drag) {
      if (!this.drag) tip.hidden = true;
      if (!hits.length) this.hover = { key: '', hits: [] };
      return;
    }
    const on = this.grabbed(hits)!;
    const curve = state.curves[on.joint];
    const constrained = curve && (curve.constrained.position.includes(on.frame) || curve.constrained.rotation.includes(on.frame));
    const keyed = curve?.keyframes.includes(on.frame);
    const tag = keyed ? ' <span class="c">keyframe (drag: IK)</span>' : constrained ? ' <span class="c">constrained</span>' : '';
    let html = `<b>${on.joint}</b> · frame <b data-testid="tooltip-frame">${on.frame}</b>${tag}`;
    if (hits.length > 1) {
      const list = hits.map((h) => `<span class="${h === on ? 'on' : ''}">${h.joint === on.joint ? '' : h.joint + ' '}${h.frame}</span>`).join('');
      html += `<div class="frames">${list}</div><div class="hint">${hits.length} overlap: click again or Tab to cycle</div>`;
    }
    tip.innerHTML = html;
    tip.style.left = `${x}px`;
    tip.style.top = `${y}px`;
    tip.hidden = false;
  }

  /** Tab, or a click on the highlighted sphere: make the next overlapping sphere current. */
  cycle(): boolean {
    const hits = this.hover.hits;
    if (hits.length < 2) return false;
    const on = this.grabbed(hits)!;
    const next = hits[(hits.indexOf(on) + 1) % hits.length];
    select(next.joint);
    setFrame(next.frame);
    if (this.pointer) this.showHover(hits, this.pointer.x, this.pointer.y);
    return true;
  }

  private dragPlane(point: Vector3): Plane {
    const normal = new Vector3();
    this.camera.getWorldDirection(normal);
    return new Plane().setFromNormalAndCoplanarPoint(normal, point);
  }

  private rayPoint(x: number, y: number, plane: Plane): Vector3 | null {
    const { w, h } = this.size();
    const ray = new Raycaster();
    ray.setFromCamera(new Vector2((x / w) * 2 - 1, -(y / h) * 2 + 1), this.camera);
    return ray.ray.intersectPlane(plane, new Vector3());
  }

  private onPointerDown(e: PointerEvent): void {
    if (e.button !== 0 || this.gizmo.dragging) return;
    const { x, y } = this.canvasPoint(e);
    this.updateHover(x, y);
    // the gizmo's handles win, but not the free-rotation ball that fills the rotate gizmo's
    // middle: curve spheres there stay grabbable
    const axis = this.gizmo.object ? this.gizmo.axis : null;
    if (axis && !(state.gizmoMode === 'rotate' && axis === 'XYZE')) return;
    let hit = this.grabbed(this.hover.hits);
    let onJoint = false;
    if (hit) e.stopImmediatePropagation();
    else if (axis) return;
    if (!hit) {
      // a skeleton joint: select it; a hand or foot on a keyframe can be dragged by IK
      const j = this.pickJoint(x, y);
      if (j < 0) return;
      select(state.info!.joints[j]);
      hit = { joint: state.info!.joints[j], frame: state.frame, position: this.currentPositions()![j].clone(), pixels: 0 };
      onJoint = true;
      if (!keyframeAt(state.frame)) {
        this.controls.enabled = false;
        this.drag = null;
        return;
      }
    }
    const plane = this.dragPlane(hit.position);
    const at = this.rayPoint(x, y, plane) ?? hit.position.clone();
    const key = keyframeAt(hit.frame);
    this.drag = {
      hit, plane, offset: hit.position.clone().sub(at), keyframe: key ? cloneKeyframe(key) : null,
      startFrame: state.frame, onJoint, id: newDragId(), moved: false, x, y,
    };
    this.controls.enabled = false;
    this.renderer.domElement.setPointerCapture(e.pointerId);
    e.preventDefault();
  }

  private onPointerMove(e: PointerEvent): void {
    const { x, y } = this.canvasPoint(e);
    this.pointer = { x, y };
    const drag = this.drag;
    if (!drag) {
      if (e.buttons === 0) this.updateHover(x, y);
      return;
    }
    if (!drag.moved) {
      if (Math.hypot(x - drag.x, y - drag.y) < 3) return;
      drag.moved = true;
      select(drag.hit.joint);
      setFrame(drag.hit.frame);
      this.tooltip.hidden = true;
      this.startCounters(drag.keyframe ? 'ik' : 'curve');
    }
    const at = this.rayPoint(x, y, drag.plane);
    if (!at) return;
    const target = at.add(drag.offset);
    const id = drag.id;
    if (drag.keyframe) {
      const info = state.info!;
      const j = jointIndex(drag.hit.joint);
      const key = info.parents[j] < 0
        ? { ...cloneKeyframe(drag.keyframe), root_position: target.toArray() as Vec3 }
        : twoBoneIk(info, drag.keyframe, j, target);
      this.sendKeyframe(key, id);
    } else {
      const position = target.toArray() as Vec3;
      state.preview = { sphere: { joint: drag.hit.joint, frame: drag.hit.frame, position } };
      signals.previewChanged.dispatch();
      edit({ op: 'set_constraint', frame: drag.hit.frame, joint: drag.hit.joint, position, drag: id });
    }
    this.invalidate();
  }

  private onPointerUp(e: PointerEvent): void {
    this.controls.enabled = true;
    const drag = this.drag;
    this.drag = null;
    if (!drag) return;
    if (this.renderer.domElement.hasPointerCapture(e.pointerId)) this.renderer.domElement.releasePointerCapture(e.pointerId);
    if (drag.moved) {
      this.stopCounters();
      endPreview();
    } else if (!drag.onJoint) {
      // a click: pick the sphere's frame, or the next overlapping one if it already was current
      if (drag.startFrame === drag.hit.frame && this.hover.hits.length > 1) this.cycle();
      else {
        select(drag.hit.joint);
        setFrame(drag.hit.frame);
      }
    }
    const { x, y } = this.canvasPoint(e);
    this.updateHover(x, y);
  }

  // ---- measurements for the test hook -----------------------------------------------------------

  private startCounters(kind: string): void {
    const s = state.stats;
    this.counters = { kind, start: performance.now(), framesDrawn: s.framesDrawn, motionsReceived: s.motionsReceived, editsSent: s.editsSent };
  }

  private stopCounters(): void {
    const c = this.counters;
    if (!c) return;
    const s = state.stats;
    s.lastDrag = {
      kind: c.kind, durationMs: performance.now() - c.start, framesDrawn: s.framesDrawn - c.framesDrawn,
      motionsReceived: s.motionsReceived - c.motionsReceived, editsSent: s.editsSent - c.editsSent,
    };
    this.counters = null;
  }

  /** The gizmo's hovered handle and the global orientation it holds (null when not shown). */
  gizmoState(): { axis: string | null; mode: string; quaternion: [number, number, number, number] } | null {
    if (!this.gizmo.object) return null;
    return { axis: this.gizmo.axis, mode: state.gizmoMode, quaternion: fromQuaternion(this.proxy.quaternion) };
  }

  /** Page coordinates (CSS pixels) of a world point. */
  worldToPage(p: Vec3): { x: number; y: number } {
    const r = this.renderer.domElement.getBoundingClientRect();
    const v = new Vector3(...p).project(this.camera);
    return { x: r.left + ((v.x + 1) / 2) * r.width, y: r.top + ((1 - v.y) / 2) * r.height };
  }

  spherePage(joint: string, frame: number): { x: number; y: number } | null {
    const p = this.curves.position(joint, frame);
    return p ? this.worldToPage(p.toArray() as Vec3) : null;
  }
}
