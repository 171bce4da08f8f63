import {
  AmbientLight, Color, DirectionalLight, GridHelper, HemisphereLight, type Material, type Mesh, type Object3D, PerspectiveCamera, Scene, Vector3,
  WebGLRenderer,
} from 'three';
import { OrbitControls } from 'three/addons/controls/OrbitControls.js';
import { CurvesView } from './curves';
import { Framing } from './framing';
import { Ghost } from './ghost';
import { keyframePose } from './kinematics';
import { motionDrawn } from './latency';
import { Picking } from './picking';
import { Posing } from './posing';
import { signals } from './signals';
import { SkeletonView } from './skeleton-view';
import type { CharacterMesh } from './character-mesh';
import { shownMesh, state, type Info, type Vec3 } from './state';

const SELECTED = new Color(0xff9f1c);
const CONTACT = new Color(0x3ddc84);

/** Take a group out of the scene and free its GPU buffers and materials. */
function disposeGroup(scene: Scene, group: Object3D): void {
  scene.remove(group);
  group.traverse((o) => {
    const drawn = o as Mesh;
    drawn.geometry?.dispose();
    for (const m of ([] as Material[]).concat(drawn.material ?? [])) m.dispose();
  });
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

/**
 * The 3D view: scene, camera and OrbitControls, the skeleton with its onion skins and the curves;
 * drawn only when something changed. What is under the pointer is Picking's, the edits made by
 * dragging are Posing's.
 */
export class Viewport {
  readonly renderer: WebGLRenderer;
  readonly camera = new PerspectiveCamera(40, 1, 0.02, 200);
  readonly scene = new Scene();
  readonly controls: OrbitControls;
  readonly curves = new CurvesView();
  readonly picking: Picking;
  readonly posing: Posing;
  readonly framing: Framing;
  private body: SkeletonView | null = null;
  private ghosts: [SkeletonView, SkeletonView] | null = null;
  /** The motion before the drag being held (ghost.ts). */
  private before: Ghost | null = null;
  private builtFor: Info | null = null;
  /** The glTF character's mesh in the scene (state.shownMesh), if any. */
  private mesh: CharacterMesh | null = null;
  private dirty = true;
  /** Resolution scale while frames follow each other (a drag, playback): adapted to the frame time. */
  private interactiveScale = 1;
  private scale = 1;
  private lastDraw = 0;
  private frameTime = 16;
  private refineTimer = 0;

  constructor(private readonly container: HTMLElement, tooltip: HTMLElement) {
    this.renderer = new WebGLRenderer({ antialias: !softwareWebGl(), powerPreference: 'high-performance' });
    this.renderer.setPixelRatio(Math.min(window.devicePixelRatio, 2));
    container.prepend(this.renderer.domElement);
    this.scene.background = new Color(0x2a2d33);
    this.scene.add(new HemisphereLight(0xdfe8ff, 0x30343a, 1.6), new AmbientLight(0xffffff, 0.25));
    const sun = new DirectionalLight(0xffffff, 1.6);
    sun.position.set(3, 6, 4);
    this.scene.add(sun);
    const grid = new GridHelper(20, 40, 0x5a606a, 0x3b4047);
    this.scene.add(grid, this.curves.group);
    this.camera.position.set(2.6, 1.8, 3.2);

    // registered before the controls' own listeners, so a press on a sphere or joint can
    // switch orbiting off before OrbitControls sees it
    const canvas = this.renderer.domElement;
    canvas.addEventListener('pointerdown', (e) => this.posing.onPointerDown(e));
    canvas.addEventListener('pointermove', (e) => this.posing.onPointerMove(e));
    canvas.addEventListener('pointerup', (e) => this.posing.onPointerUp(e));
    canvas.addEventListener('pointerleave', () => this.picking.leave());
    this.controls = new OrbitControls(this.camera, canvas);
    this.controls.target.set(0, 0.6, 0.5);
    this.controls.enableDamping = false;
    this.controls.addEventListener('change', () => this.invalidate());
    this.picking = new Picking(this, tooltip, () => this.posing.pressed);
    this.posing = new Posing(this, this.picking);
    this.framing = new Framing(this);

    new ResizeObserver(() => this.resize()).observe(container);
    this.resize();

    const redraw = () => this.invalidate();
    signals.sessionOpened.add(() => this.rebuild());
    for (const s of [signals.motionChanged, signals.projectChanged, signals.frameChanged, signals.selectionChanged,
      signals.curveJointsChanged, signals.previewChanged, signals.playingChanged]) s.add(redraw);
    requestAnimationFrame((t) => this.loop(t));
  }

  invalidate(): void {
    this.dirty = true;
  }

  /** A drag of `joint` begins: show the motion as it is now, faintly, until `hideGhost`. */
  showGhost(joint: string): void {
    this.before?.show(joint);
    this.invalidate();
  }

  hideGhost(): void {
    if (!this.before?.visible) return;
    this.before.hide();
    this.invalidate();
  }

  /** What the drag ghost shows, for the test hook (null when none is shown). */
  ghostInfo(): ReturnType<Ghost['info']> {
    return this.before?.info() ?? null;
  }

  /** The skeleton views, made again when the session animates another skeleton (a character). */
  private rebuild(): void {
    const info = state.info;
    if (!info) return;
    if (this.builtFor !== info) {
      for (const old of [this.body, ...(this.ghosts ?? []), this.before]) if (old) disposeGroup(this.scene, old.group);
      this.builtFor = info;
      this.body = new SkeletonView(info, 0xc9ced6);
      this.ghosts = [new SkeletonView(info, 0x4a7dff, 0.22), new SkeletonView(info, 0xff4a5a, 0.22)];
      this.before = new Ghost(info);
      this.scene.add(this.body.group, this.ghosts[0].group, this.ghosts[1].group, this.before.group);
    }
    const mesh = shownMesh();
    if (mesh !== this.mesh) {
      if (this.mesh) this.scene.remove(this.mesh.group);
      if (mesh) this.scene.add(mesh.group);
      this.mesh = mesh;
    }
    this.invalidate();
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

  // Only a change is drawn (a pointer move, a reply, the playhead): a frame drawn again unchanged
  // takes the CPU that the server's regeneration needs when both share a machine.
  private loop(time: number): void {
    requestAnimationFrame((t) => this.loop(t));
    signals.animationFrame.dispatch(time);
    if (!this.dirty) return;
    this.dirty = false;
    this.adaptResolution(time);
    this.draw();
    this.renderer.render(this.scene, this.camera);
    state.stats.framesDrawn++;
    motionDrawn();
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

  /** The pose shown at the current frame (global positions [J]): the pose being edited, or the generated one. */
  currentPositions(): Vector3[] | null {
    const info = state.info;
    const m = state.motion;
    // on a new character its info comes before its first motion: the last one is of other bones
    if (!info || !m || m.joints.length !== info.joints.length) return null;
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
    if (this.mesh) {
      const pose = state.preview.pose;
      const t = Math.min(state.frame, m.rotations.length - 1);
      if (pose && pose.frame === state.frame) this.mesh.setPose(info.joints.map((j) => pose.rotations[j]), pose.root_position);
      else this.mesh.setPose(m.rotations[t], m.root_positions[t]);
    }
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
    this.before?.update();
    this.curves.update();
    this.posing.updateGizmo(positions);
  }

  /** Page coordinates (CSS pixels) of a world point. */
  worldToPage(p: Vec3): { x: number; y: number } {
    const r = this.renderer.domElement.getBoundingClientRect();
    // the camera as it is now: a follow or a framing may have moved it since the last draw
    this.camera.updateMatrixWorld();
    const v = new Vector3(...p).project(this.camera);
    return { x: r.left + ((v.x + 1) / 2) * r.width, y: r.top + ((1 - v.y) / 2) * r.height };
  }

  spherePage(joint: string, frame: number): { x: number; y: number } | null {
    const p = this.curves.position(joint, frame);
    return p ? this.worldToPage(p.toArray() as Vec3) : null;
  }
}
