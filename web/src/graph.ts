import { fromQuaternion } from './api';
import { cloneKeyframe, eulerToQuaternion, keyframePose } from './kinematics';
import { edit, endPreview, newDragId, select, setFrame } from './session';
import { signals } from './signals';
import { frames, jointIndex, keyframeAt, state, type Curve, type Vec3, type WireQuat } from './state';

const AXIS_COLOURS: Record<string, string> = { X: '#ff5c6c', Y: '#5fd35f', Z: '#4aa3ff' };
const M = { left: 46, right: 12, top: 10, bottom: 18 };
const DEG = 180 / Math.PI;

/** Frame and value to canvas pixels and back, and the canvas's size in CSS pixels. */
interface Geometry {
  w: number;
  h: number;
  x(frame: number): number;
  y(value: number): number;
  value(y: number): number;
}

interface GraphDrag {
  channel: number;
  frame: number;
  id: string;
  euler: Vec3;
  moved: boolean;
}

/**
 * The graph editor: the selected joint's global orientation as three continuous Euler curves
 * (the server's order). Dragging a point up or down sets a rotation constraint at its frame
 * (on a keyframe, the keyframe's local rotation) and regenerates while dragging.
 */
export class GraphEditor {
  private readonly ctx: CanvasRenderingContext2D;
  private range: [number, number] = [-1, 1];
  private drag: GraphDrag | null = null;
  private hover: { channel: number; frame: number } | null = null;
  /** The last dropped value and the quaternion sent for it (for checking the convention). */
  lastDrop: { joint: string; frame: number; euler: Vec3; order: string; quaternion: WireQuat } | null = null;
  private dirty = true;

  constructor(private readonly canvas: HTMLCanvasElement, private readonly jointSelect: HTMLSelectElement, private readonly legend: HTMLElement) {
    this.ctx = canvas.getContext('2d')!;
    canvas.addEventListener('pointerdown', (e) => this.onDown(e));
    canvas.addEventListener('pointermove', (e) => this.onMove(e));
    canvas.addEventListener('pointerup', (e) => this.onUp(e));
    canvas.addEventListener('pointerleave', () => {
      this.hover = null;
      this.invalidate();
    });
    jointSelect.addEventListener('change', () => select(jointSelect.value || null));
    new ResizeObserver(() => this.invalidate()).observe(canvas);
    const redraw = () => this.invalidate();
    signals.sessionOpened.add(() => this.fillJoints());
    for (const s of [signals.motionChanged, signals.frameChanged, signals.previewChanged, signals.projectChanged]) s.add(redraw);
    signals.selectionChanged.add(() => {
      this.jointSelect.value = state.selectedJoint ?? '';
      this.invalidate();
    });
    const loop = () => {
      requestAnimationFrame(loop);
      if (this.dirty) {
        this.dirty = false;
        this.draw();
      }
    };
    requestAnimationFrame(loop);
  }

  invalidate(): void {
    this.dirty = true;
  }

  private fillJoints(): void {
    const joints = state.info?.joints ?? [];
    this.jointSelect.replaceChildren(...joints.map((j) => new Option(j, j)));
    this.jointSelect.value = state.selectedJoint ?? '';
  }

  private curve() {
    return state.selectedJoint ? state.curves[state.selectedJoint] : undefined;
  }

  /** Euler triple shown at a frame: the value being dragged there, or the generated one. */
  private eulerAt(frame: number): Vec3 | undefined {
    const held = state.preview.euler;
    if (held && held.joint === state.selectedJoint && held.frame === frame) return held.euler;
    return this.curve()?.euler[frame];
  }

  /** Frame and value to canvas pixels and back, for what the curves are now (drawn or not yet). */
  private geometry(): Geometry {
    this.fitRange();
    const w = this.canvas.clientWidth;
    const h = this.canvas.clientHeight;
    const n = Math.max(2, frames());
    const [lo, hi] = this.range;
    return {
      w, h,
      x: (f: number) => M.left + (f / (n - 1)) * (w - M.left - M.right),
      y: (v: number) => M.top + ((hi - v) / (hi - lo)) * (h - M.top - M.bottom),
      value: (y: number) => hi - ((y - M.top) / (h - M.top - M.bottom)) * (hi - lo),
    };
  }

  /** The value range to plot: fitted to the curves, and kept still during a drag. */
  private fitRange(): void {
    const curve = this.curve();
    if (!curve || this.drag) return;
    let lo = Infinity;
    let hi = -Infinity;
    for (const e of curve.euler) for (const v of e) {
      lo = Math.min(lo, v);
      hi = Math.max(hi, v);
    }
    const pad = Math.max((hi - lo) * 0.15, 0.35);
    this.range = [lo - pad, hi + pad];
  }

  private draw(): void {
    this.clear();
    const curve = this.curve();
    const n = frames();
    if (!curve || n < 2) {
      this.drawPrompt();
      return;
    }
    const g = this.geometry();
    const order = curve.euler_order.toUpperCase();
    this.showLegend(order);
    this.ctx.font = '10px system-ui, sans-serif';
    this.ctx.lineWidth = 1;
    this.drawAxes(g, n);
    this.drawMarkers(g, curve.keyframes);
    this.drawCurves(g, n, curve, order);
    this.drawLabel(g, order);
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
    ctx.fillText('Select a joint (click it in the viewport, or pick it above) to see its rotation curves.', M.left, 30);
    this.legend.textContent = '';
  }

  private showLegend(order: string): void {
    const legend = [...order].map((a) => `<span style="color:${AXIS_COLOURS[a]}">${a}</span>`).join('') + `<span class="hint">${order} (deg)</span>`;
    if (this.legend.innerHTML !== legend) this.legend.innerHTML = legend;
  }

  /** Degree grid lines with their labels, and frame numbers along the bottom. */
  private drawAxes(g: Geometry, n: number): void {
    const { ctx } = this;
    const [lo, hi] = this.range;
    const stepDeg = [5, 10, 15, 30, 45, 90, 180].find((s) => ((hi - lo) * DEG) / s <= 8) ?? 360;
    ctx.textAlign = 'right';
    for (let d = Math.ceil((lo * DEG) / stepDeg) * stepDeg; d <= hi * DEG; d += stepDeg) {
      const y = Math.round(g.y(d / DEG)) + 0.5;
      ctx.strokeStyle = d === 0 ? '#4a5059' : '#2c3036';
      ctx.beginPath();
      ctx.moveTo(M.left, y);
      ctx.lineTo(g.w - M.right, y);
      ctx.stroke();
      ctx.fillStyle = '#8b929c';
      ctx.fillText(`${d}°`, M.left - 4, y + 3);
    }
    ctx.textAlign = 'center';
    const fstep = [1, 2, 5, 10, 20, 50, 100].find((s) => n / s <= (g.w - M.left) / 30) ?? 200;
    for (let f = 0; f < n; f += fstep) ctx.fillText(String(f), g.x(f), g.h - 5);
  }

  /** Bands at the keyframes and a line at the current frame. */
  private drawMarkers(g: Geometry, keyframes: number[]): void {
    const { ctx } = this;
    for (const k of keyframes) {
      ctx.fillStyle = 'rgba(255, 209, 102, 0.08)';
      ctx.fillRect(g.x(k) - 4, M.top, 8, g.h - M.top - M.bottom);
    }
    ctx.strokeStyle = '#4aa3ff';
    ctx.beginPath();
    ctx.moveTo(g.x(state.frame), M.top);
    ctx.lineTo(g.x(state.frame), g.h - M.bottom);
    ctx.stroke();
  }

  private drawCurves(g: Geometry, n: number, curve: Curve, order: string): void {
    const constrained = new Set(curve.constrained.rotation);
    const keyed = new Set(curve.keyframes);
    for (let c = 0; c < 3; c++) {
      const colour = AXIS_COLOURS[order[c]] ?? '#ccc';
      this.drawLine(g, n, c, colour);
      this.drawPoints(g, n, c, colour, keyed, constrained);
    }
  }

  private drawLine(g: Geometry, n: number, channel: number, colour: string): void {
    const { ctx } = this;
    ctx.strokeStyle = colour;
    ctx.lineWidth = 1.5;
    ctx.beginPath();
    for (let f = 0; f < n; f++) {
      const e = this.eulerAt(f);
      if (!e) continue;
      if (f === 0) ctx.moveTo(g.x(f), g.y(e[channel]));
      else ctx.lineTo(g.x(f), g.y(e[channel]));
    }
    ctx.stroke();
  }

  /** One channel's points: keyframes and constraints coloured, a ring on constraints, the held, hovered and current one larger. */
  private drawPoints(g: Geometry, n: number, channel: number, colour: string, keyed: Set<number>, constrained: Set<number>): void {
    const { ctx } = this;
    ctx.lineWidth = 1;
    for (let f = 0; f < n; f++) {
      const e = this.eulerAt(f);
      if (!e) continue;
      const x = g.x(f);
      const y = g.y(e[channel]);
      const held = this.drag && this.drag.frame === f && this.drag.channel === channel;
      const big = held || (this.hover && this.hover.frame === f && this.hover.channel === channel);
      ctx.fillStyle = keyed.has(f) ? '#ffd166' : constrained.has(f) || held ? '#f472b6' : colour;
      ctx.beginPath();
      ctx.arc(x, y, big ? 5 : f === state.frame ? 4 : 2.6, 0, Math.PI * 2);
      ctx.fill();
      if (constrained.has(f)) {
        ctx.strokeStyle = '#f472b6';
        ctx.beginPath();
        ctx.arc(x, y, 6, 0, Math.PI * 2);
        ctx.stroke();
      }
    }
  }

  /** The value of the point being dragged, or else hovered, beside it. */
  private drawLabel(g: Geometry, order: string): void {
    const { ctx } = this;
    const label = this.drag ?? this.hover;
    if (!label) return;
    const e = this.eulerAt(label.frame);
    if (!e) return;
    const text = `${order[label.channel]} ${(e[label.channel] * DEG).toFixed(1)}° · frame ${label.frame}`;
    const x = Math.min(g.x(label.frame) + 8, g.w - ctx.measureText(text).width - 14);
    const y = Math.max(g.y(e[label.channel]) - 10, 20);
    ctx.textAlign = 'left';
    ctx.fillStyle = 'rgba(20,22,26,.9)';
    ctx.fillRect(x - 4, y - 11, ctx.measureText(text).width + 8, 15);
    ctx.fillStyle = '#fff';
    ctx.fillText(text, x, y);
  }

  /** The point under (x, y) in canvas pixels, if any. */
  private hit(x: number, y: number): { channel: number; frame: number } | null {
    const curve = this.curve();
    if (!curve) return null;
    const g = this.geometry();
    let best: { channel: number; frame: number } | null = null;
    let bestDistance = 8;
    for (let f = 0; f < Math.min(frames(), curve.euler.length); f++) {
      for (let c = 0; c < 3; c++) {
        const d = Math.hypot(g.x(f) - x, g.y(curve.euler[f][c]) - y);
        if (d < bestDistance) {
          best = { channel: c, frame: f };
          bestDistance = d;
        }
      }
    }
    return best;
  }

  private onDown(e: PointerEvent): void {
    if (e.button !== 0) return;
    const hit = this.hit(e.offsetX, e.offsetY);
    if (!hit) {
      setFrame(Math.round(((e.offsetX - M.left) / (this.canvas.clientWidth - M.left - M.right)) * (frames() - 1)));
      return;
    }
    const euler = this.curve()!.euler[hit.frame];
    this.drag = { ...hit, id: newDragId(), euler: [...euler] as Vec3, moved: false };
    this.canvas.setPointerCapture(e.pointerId);
    setFrame(hit.frame);
    this.invalidate();
  }

  private onMove(e: PointerEvent): void {
    const drag = this.drag;
    if (!drag) {
      const hover = this.hit(e.offsetX, e.offsetY);
      if (hover?.frame !== this.hover?.frame || hover?.channel !== this.hover?.channel) {
        this.hover = hover;
        this.invalidate();
      }
      return;
    }
    const joint = state.selectedJoint;
    const curve = this.curve();
    if (!joint || !curve) return;
    drag.moved = true;
    const euler = [...drag.euler] as Vec3;
    euler[drag.channel] = this.geometry().value(e.offsetY);
    const global = eulerToQuaternion(euler, curve.euler_order);
    const quaternion = fromQuaternion(global);
    this.lastDrop = { joint, frame: drag.frame, euler, order: curve.euler_order, quaternion };
    state.preview = { euler: { joint, frame: drag.frame, euler } };
    signals.previewChanged.dispatch();
    const key = keyframeAt(drag.frame);
    if (key) {
      // a keyframe holds local rotations: turn the global orientation into the joint's local one
      const info = state.info!;
      const j = jointIndex(joint);
      const p = info.parents[j];
      const local = p < 0 ? global : keyframePose(info, key).rotations[p].clone().invert().multiply(global);
      const next = cloneKeyframe(key);
      next.rotations[joint] = fromQuaternion(local.normalize());
      edit({ op: 'set_keyframe', frame: next.frame, root_position: next.root_position, rotations: next.rotations, drag: drag.id });
    } else {
      edit({ op: 'set_constraint', frame: drag.frame, joint, rotation: quaternion, drag: drag.id });
    }
    this.invalidate();
  }

  private onUp(e: PointerEvent): void {
    const drag = this.drag;
    this.drag = null;
    if (this.canvas.hasPointerCapture(e.pointerId)) this.canvas.releasePointerCapture(e.pointerId);
    if (drag?.moved) endPreview();
    this.invalidate();
  }

  /** Page coordinates of a plotted point (channel 0..2 in the curve's order). */
  pointPage(channel: number, frame: number): { x: number; y: number } | null {
    const e = this.eulerAt(frame);
    if (!e) return null;
    const r = this.canvas.getBoundingClientRect();
    const g = this.geometry();
    return { x: r.left + g.x(frame), y: r.top + g.y(e[channel]) };
  }
}
