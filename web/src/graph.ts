import type { Quaternion } from 'three';
import type { LiveEdit } from './api';
import { dialogOpen } from './dialog';
import { drawFrameNumbers, drawLabel, drawLane, frameAt, valueAt, visibleFrames, xOf, yOf, type LaneBox, type Marks, type PointRef, type TimeAxis } from './graph-draw';
import { laneEdit, parentRotation, rootJoint, shownLanes, type Lane } from './graph-lanes';
import { padded, Span, wheelFactor } from './graph-view';
import { edit, endPreview, newDragId, select, setFrame } from './session';
import { isTyping } from './shortcuts';
import { signals } from './signals';
import { frames, state, type GraphLane, type Vec3, type WireQuat } from './state';

const M = { left: 46, right: 12, top: 8, bottom: 18 };
/** Pixels between stacked lanes. */
const GAP = 12;
/** The smallest value span a lane zooms to (radians: about half a degree; meters: 5 mm), and the margin a fit leaves. */
const MIN_SPAN: Record<Lane['unit'], number> = { deg: 0.01, m: 0.005 };
const MIN_PAD: Record<Lane['unit'], number> = { deg: 0.35, m: 0.05 };

interface GraphDrag {
  point: PointRef;
  joint: string;
  id: string;
  /** The lane's three values at the press, the dragged one then moved: the server frees the others of a rotation. */
  values: Vec3;
  /** For a local rotation: the parent's global orientation at the press, which the new local rotation turns. */
  parent: Quaternion | null;
  moved: boolean;
}

/** The last value sent by a drag and the edit made of it (for tests checking conventions). */
export interface GraphDrop {
  lane: GraphLane;
  joint: string;
  frame: number;
  values: Vec3;
  axes: string;
  edit: LiveEdit;
  parent?: WireQuat;
}

/**
 * The graph editor: the selected joint's rotation as three continuous Euler curves (the server's
 * order; global, or local to its parent), and the root's position when the root is selected or
 * asked for. A point only moves up or down: its frame is the one pressed. A rotation drag pins
 * the dragged channel only; the other two stay what the motion gives them (a keyframe's pose, and
 * the root's position, keep theirs). The wheel zooms a lane's values around the pointer,
 * Shift+wheel the frames; a middle drag pans both; F over the graph frames the curves again.
 */
export class GraphEditor {
  private readonly canvas: HTMLCanvasElement;
  private readonly ctx: CanvasRenderingContext2D;
  private readonly jointSelect: HTMLSelectElement;
  private readonly rootToggle: HTMLInputElement;
  private readonly time = new Span(2);
  private readonly spans: Record<GraphLane, Span> = { global: new Span(MIN_SPAN.deg), local: new Span(MIN_SPAN.deg), root: new Span(MIN_SPAN.m) };
  private drag: GraphDrag | null = null;
  private pan: { x: number; y: number; lane: GraphLane | null } | null = null;
  private hover: PointRef | null = null;
  lastDrop: GraphDrop | null = null;
  private dirty = true;

  constructor(private readonly section: HTMLElement) {
    this.canvas = section.querySelector('canvas')!;
    // rasterised on the CPU (willReadFrequently): without a GPU, Chromium's accelerated 2D canvas
    // goes through software WebGL, which costs a drag's frames more than drawing this small canvas
    this.ctx = this.canvas.getContext('2d', { willReadFrequently: true })!;
    this.jointSelect = section.querySelector('[data-testid=graph-joint]')!;
    this.rootToggle = section.querySelector('[data-testid=graph-root]')!;
    this.listen();
    const redraw = () => this.invalidate();
    signals.sessionOpened.add(() => this.fillJoints());
    for (const s of [signals.motionChanged, signals.frameChanged, signals.previewChanged, signals.projectChanged]) s.add(redraw);
    signals.selectionChanged.add(() => {
      this.jointSelect.value = state.selectedJoint ?? '';
      // another joint's curves: its lanes are fitted to them again (the frames shown stay)
      for (const span of Object.values(this.spans)) span.follows = true;
      this.syncControls();
    });
    this.syncControls();
    const loop = () => {
      requestAnimationFrame(loop);
      if (this.dirty) {
        this.dirty = false;
        this.draw();
      }
    };
    requestAnimationFrame(loop);
  }

  private listen(): void {
    const { canvas } = this;
    canvas.addEventListener('pointerdown', (e) => this.onDown(e));
    canvas.addEventListener('pointermove', (e) => this.onMove(e));
    canvas.addEventListener('pointerup', (e) => this.onUp(e));
    canvas.addEventListener('pointerleave', () => {
      this.hover = null;
      this.invalidate();
    });
    canvas.addEventListener('wheel', (e) => this.onWheel(e), { passive: false });
    // before the editor's shortcuts (a bubbling listener on window): F over the graph is the graph's
    window.addEventListener('keydown', (e) => this.onKey(e), true);
    this.jointSelect.addEventListener('change', () => select(this.jointSelect.value || null));
    for (const b of this.section.querySelectorAll<HTMLButtonElement>('button[data-space]')) {
      b.addEventListener('click', () => {
        state.graph.space = b.dataset.space as 'global' | 'local';
        this.syncControls();
      });
    }
    this.rootToggle.addEventListener('change', () => {
      state.graph.rootPosition = this.rootToggle.checked;
      this.syncControls();
    });
    new ResizeObserver(() => this.invalidate()).observe(canvas);
  }

  /** The buttons as the state has them; the root's position is always shown with the root selected. */
  private syncControls(): void {
    for (const b of this.section.querySelectorAll<HTMLButtonElement>('button[data-space]')) b.classList.toggle('active', b.dataset.space === state.graph.space);
    const rootSelected = !!state.selectedJoint && state.selectedJoint === rootJoint();
    this.rootToggle.checked = state.graph.rootPosition || rootSelected;
    this.rootToggle.disabled = rootSelected;
    this.invalidate();
  }

  invalidate(): void {
    this.dirty = true;
  }

  private fillJoints(): void {
    const joints = state.info?.joints ?? [];
    this.jointSelect.replaceChildren(...joints.map((j) => new Option(j, j)));
    this.jointSelect.value = state.selectedJoint ?? '';
  }

  /** The lanes shown, stacked, and the frames across; spans follow their curves unless zoomed or a point is held. */
  private layout(): { time: TimeAxis; boxes: LaneBox[] } {
    const w = this.canvas.clientWidth;
    const h = this.canvas.clientHeight;
    const n = frames();
    const held = !!this.drag;
    const time: TimeAxis = { left: M.left, right: w - M.right, span: this.time, frames: n };
    // half a point's width beyond the first and last frame, so their points are not cut off
    const pad = (7 * Math.max(1, n - 1)) / Math.max(1, time.right - time.left);
    this.time.fit(-pad, n - 1 + pad, held);
    const lanes = shownLanes();
    const height = (h - M.top - M.bottom - GAP * (lanes.length - 1)) / Math.max(1, lanes.length);
    const boxes = lanes.map((lane, i) => {
      const span = this.spans[lane.kind];
      const [lo, hi] = padded(lane.values.flat(), MIN_PAD[lane.unit]);
      span.fit(lo, hi, held);
      const top = M.top + i * (height + GAP);
      return { lane, span, top, bottom: top + height };
    });
    return { time, boxes };
  }

  private marks(): Marks {
    const held = state.preview.graph;
    return {
      held: this.drag?.point ?? null,
      hover: this.hover,
      frame: state.frame,
      keyframes: new Set(state.session?.project.keyframes.map((k) => k.frame) ?? []),
      at: (lane, f) => (held && held.lane === lane.kind && held.joint === lane.joint && held.frame === f ? held.values : lane.values[f]),
    };
  }

  private draw(): void {
    this.clear();
    const { time, boxes } = this.layout();
    if (!boxes.length || time.frames < 2) {
      this.drawPrompt();
      return;
    }
    const marks = this.marks();
    for (const b of boxes) drawLane(this.ctx, time, b, marks);
    drawFrameNumbers(this.ctx, time, this.canvas.clientHeight - 5);
    const label = marks.held ?? marks.hover;
    const box = label && boxes.find((b) => b.lane.kind === label.lane);
    const values = box && marks.at(box.lane, label.frame);
    if (label && box && values) drawLabel(this.ctx, time, box, label, values, this.canvas.clientWidth);
  }

  /** Sizes the backing store to the element at the screen's pixel ratio, then clears it. */
  private clear(): void {
    const { canvas, ctx } = this;
    const dpr = window.devicePixelRatio || 1;
    const { clientWidth: w, clientHeight: h } = canvas;
    if (canvas.width !== Math.round(w * dpr) || canvas.height !== Math.round(h * dpr)) {
      canvas.width = Math.round(w * dpr);
      canvas.height = Math.round(h * dpr);
    }
    ctx.setTransform(dpr, 0, 0, dpr, 0, 0);
    ctx.clearRect(0, 0, w, h);
  }

  private drawPrompt(): void {
    const { ctx } = this;
    ctx.fillStyle = '#8b929c';
    ctx.font = '12px system-ui, sans-serif';
    ctx.textAlign = 'left';
    ctx.fillText('Select a joint (click it in the viewport, or pick it above) to see its rotation curves.', M.left, 30);
  }

  /** The lane whose rows hold canvas row `y`, if any. */
  private boxAt(boxes: LaneBox[], y: number): LaneBox | undefined {
    return boxes.find((b) => y >= b.top && y <= b.bottom);
  }

  /** The point under (x, y) in canvas pixels, if any (only points inside their lane are seen). */
  private hit(x: number, y: number): PointRef | null {
    const { time, boxes } = this.layout();
    const box = this.boxAt(boxes, y);
    if (!box || x < time.left || x > time.right) return null;
    let best: PointRef | null = null;
    let bestDistance = 8;
    for (const f of visibleFrames(time)) {
      const v = box.lane.values[f];
      for (let c = 0; v && c < 3; c++) {
        const d = Math.hypot(xOf(time, f) - x, yOf(box, v[c]) - y);
        if (d < bestDistance) {
          best = { lane: box.lane.kind, channel: c, frame: f };
          bestDistance = d;
        }
      }
    }
    return best;
  }

  private onDown(e: PointerEvent): void {
    if (e.button === 1) {
      // the middle button pans; its own default (autoscroll, paste) would fight it
      e.preventDefault();
      this.pan = { x: e.offsetX, y: e.offsetY, lane: this.boxAt(this.layout().boxes, e.offsetY)?.lane.kind ?? null };
      this.canvas.setPointerCapture(e.pointerId);
      return;
    }
    if (e.button !== 0) return;
    const hit = this.hit(e.offsetX, e.offsetY);
    if (!hit) {
      const { time } = this.layout();
      if (e.offsetX >= time.left && e.offsetX <= time.right) setFrame(frameAt(time, e.offsetX));
      return;
    }
    const lane = this.layout().boxes.find((b) => b.lane.kind === hit.lane)!.lane;
    this.drag = { point: hit, joint: lane.joint, id: newDragId(), values: [...lane.values[hit.frame]] as Vec3, parent: parentRotation(lane, hit.frame), moved: false };
    this.canvas.setPointerCapture(e.pointerId);
    setFrame(hit.frame);
    this.invalidate();
  }

  private onMove(e: PointerEvent): void {
    if (this.pan) this.panBy(e);
    else if (this.drag) this.dragTo(this.drag, e.offsetY);
    else {
      const hover = this.hit(e.offsetX, e.offsetY);
      if (hover?.lane !== this.hover?.lane || hover?.frame !== this.hover?.frame || hover?.channel !== this.hover?.channel) {
        this.hover = hover;
        this.invalidate();
      }
    }
  }

  /** A held point at canvas row `y`: only its value follows the pointer, never its frame. */
  private dragTo(drag: GraphDrag, y: number): void {
    const box = this.layout().boxes.find((b) => b.lane.kind === drag.point.lane);
    if (!box || box.lane.joint !== drag.joint) return;
    drag.moved = true;
    const { lane } = box;
    const { frame, channel } = drag.point;
    const values = [...drag.values] as Vec3;
    values[channel] = valueAt(box, y);
    const made = laneEdit(lane, frame, values, channel, drag.id, drag.parent);
    this.lastDrop = { lane: lane.kind, joint: lane.joint, frame, values, axes: lane.axes, ...made };
    state.preview = { graph: { lane: lane.kind, joint: lane.joint, frame, values } };
    signals.previewChanged.dispatch();
    edit(made.edit);
  }

  /** A middle drag: the frames follow the pointer sideways, the lane pressed on follows it up and down. */
  private panBy(e: PointerEvent): void {
    const pan = this.pan!;
    const { time, boxes } = this.layout();
    this.time.pan((-(e.offsetX - pan.x) * this.time.size) / (time.right - time.left));
    const box = boxes.find((b) => b.lane.kind === pan.lane);
    if (box) box.span.pan(((e.offsetY - pan.y) * box.span.size) / (box.bottom - box.top));
    pan.x = e.offsetX;
    pan.y = e.offsetY;
    this.invalidate();
  }

  private onUp(e: PointerEvent): void {
    const drag = this.drag;
    this.drag = null;
    this.pan = null;
    if (this.canvas.hasPointerCapture(e.pointerId)) this.canvas.releasePointerCapture(e.pointerId);
    if (drag?.moved) endPreview();
    this.invalidate();
  }

  /** The wheel zooms the values of the lane under the pointer around it; with Shift, the frames. */
  private onWheel(e: WheelEvent): void {
    if (e.ctrlKey) return; // the browser's own zoom
    e.preventDefault();
    const { time, boxes } = this.layout();
    if (e.shiftKey) {
      // Shift turns a vertical wheel into a horizontal one in some browsers
      this.time.zoom(frameAt(time, e.offsetX), wheelFactor(e.deltaY || e.deltaX));
    } else {
      const box = this.boxAt(boxes, e.offsetY);
      if (!box) return;
      box.span.zoom(valueAt(box, e.offsetY), wheelFactor(e.deltaY));
    }
    this.invalidate();
  }

  /** F with the pointer over the graph frames its curves (every frame, every value) instead of the viewport's selection. */
  private onKey(e: KeyboardEvent): void {
    if (e.key.toLowerCase() !== 'f' || e.shiftKey || e.ctrlKey || e.metaKey || e.altKey) return;
    if (isTyping(e.target) || dialogOpen() || !this.section.matches(':hover')) return;
    e.preventDefault();
    e.stopImmediatePropagation();
    this.time.follows = true;
    for (const span of Object.values(this.spans)) span.follows = true;
    this.invalidate();
  }

  /** Page coordinates of a plotted point (channel 0..2 in the lane's order; the first lane shown unless named). */
  pointPage(channel: number, frame: number, lane?: GraphLane): { x: number; y: number } | null {
    const { time, boxes } = this.layout();
    const box = lane ? boxes.find((b) => b.lane.kind === lane) : boxes[0];
    const v = box && this.marks().at(box.lane, frame);
    if (!box || !v) return null;
    const r = this.canvas.getBoundingClientRect();
    return { x: r.left + xOf(time, frame), y: r.top + yOf(box, v[channel]) };
  }

  /** What the graph shows: the frames, and each lane's joint, axes, values and value span. */
  view() {
    const { time, boxes } = this.layout();
    return {
      time: { lo: time.span.lo, hi: time.span.hi, follows: time.span.follows },
      lanes: boxes.map(({ lane, span }) => ({ kind: lane.kind, joint: lane.joint, axes: lane.axes, values: lane.values, lo: span.lo, hi: span.hi, follows: span.follows })),
    };
  }
}
