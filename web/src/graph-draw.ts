import type { Lane } from './graph-lanes';
import type { Span } from './graph-view';
import type { Vec3 } from './state';

const AXIS_COLOURS: Record<string, string> = { X: '#ff5c6c', Y: '#5fd35f', Z: '#4aa3ff' };
const DEG = 180 / Math.PI;
const TITLES: Record<Lane['kind'], string> = { global: 'global rotation', local: 'local rotation', root: 'root position' };

/** The frames shown, laid out across the plot's width (CSS pixels). */
export interface TimeAxis {
  left: number;
  right: number;
  span: Span;
  frames: number;
}

/** A lane laid out on the canvas: its rows of pixels and the values shown in them. */
export interface LaneBox {
  lane: Lane;
  span: Span;
  top: number;
  bottom: number;
}

/** A point of a lane: one channel at one frame. */
export interface PointRef {
  lane: Lane['kind'];
  channel: number;
  frame: number;
}

/** What the points show besides the values: the one held, the one hovered, the current frame. */
export interface Marks {
  held: PointRef | null;
  hover: PointRef | null;
  frame: number;
  keyframes: Set<number>;
  /** A lane's values at a frame as shown (the held ones while a point is dragged). */
  at(lane: Lane, frame: number): Vec3 | undefined;
}

export const xOf = (t: TimeAxis, f: number) => t.left + ((f - t.span.lo) / t.span.size) * (t.right - t.left);
export const frameAt = (t: TimeAxis, x: number) => t.span.lo + ((x - t.left) / (t.right - t.left)) * t.span.size;
export const yOf = (b: LaneBox, v: number) => b.top + ((b.span.hi - v) / b.span.size) * (b.bottom - b.top);
export const valueAt = (b: LaneBox, y: number) => b.span.hi - ((y - b.top) / (b.bottom - b.top)) * b.span.size;

/** Whole frames of the shot inside the time span (and one either side, so lines reach the edges). */
export function visibleFrames(t: TimeAxis, margin = 0): number[] {
  const first = Math.max(0, Math.ceil(t.span.lo) - margin);
  const last = Math.min(t.frames - 1, Math.floor(t.span.hi) + margin);
  const out: number[] = [];
  for (let f = first; f <= last; f++) out.push(f);
  return out;
}

const STEPS: Record<Lane['unit'], number[]> = {
  deg: [0.1, 0.2, 0.5, 1, 2, 5, 10, 15, 30, 45, 90, 180, 360],
  m: [0.001, 0.002, 0.005, 0.01, 0.02, 0.05, 0.1, 0.2, 0.5, 1, 2, 5, 10, 20, 50, 100],
};

/** A round grid step in the lane's unit (degrees or meters) giving at most `lines` lines over `size`. */
function gridStep(unit: Lane['unit'], size: number, lines: number): number {
  return STEPS[unit].find((s) => size / s <= lines) ?? size / lines;
}

/** One lane: its grid with labels, the keyframe bands and the current frame, then its curves and points. */
export function drawLane(ctx: CanvasRenderingContext2D, t: TimeAxis, b: LaneBox, marks: Marks): void {
  const scale = b.lane.unit === 'deg' ? DEG : 1;
  const step = gridStep(b.lane.unit, b.span.size * scale, Math.max(2, (b.bottom - b.top) / 22));
  const decimals = Math.max(0, -Math.floor(Math.log10(step) + 1e-9));
  ctx.save();
  ctx.font = '10px system-ui, sans-serif';
  ctx.textAlign = 'right';
  for (let v = Math.ceil((b.span.lo * scale) / step) * step; v <= b.span.hi * scale; v += step) {
    const y = Math.round(yOf(b, v / scale)) + 0.5;
    ctx.strokeStyle = Math.abs(v) < step / 2 ? '#4a5059' : '#2c3036';
    ctx.beginPath();
    ctx.moveTo(t.left, y);
    ctx.lineTo(t.right, y);
    ctx.stroke();
    ctx.fillStyle = '#8b929c';
    ctx.fillText(`${v.toFixed(decimals)}${b.lane.unit === 'deg' ? '°' : ''}`, t.left - 4, y + 3);
  }
  ctx.beginPath();
  ctx.rect(t.left, b.top, t.right - t.left, b.bottom - b.top);
  ctx.clip();
  drawMarkers(ctx, t, b, marks);
  for (let c = 0; c < 3; c++) drawChannel(ctx, t, b, c, marks);
  drawTitle(ctx, t, b);
  ctx.restore();
}

function drawMarkers(ctx: CanvasRenderingContext2D, t: TimeAxis, b: LaneBox, marks: Marks): void {
  ctx.fillStyle = 'rgba(255, 209, 102, 0.08)';
  for (const k of marks.keyframes) ctx.fillRect(xOf(t, k) - 4, b.top, 8, b.bottom - b.top);
  ctx.strokeStyle = '#4aa3ff';
  ctx.lineWidth = 1;
  ctx.beginPath();
  ctx.moveTo(xOf(t, marks.frame), b.top);
  ctx.lineTo(xOf(t, marks.frame), b.bottom);
  ctx.stroke();
}

/** One channel: its line, then its points (keyframes gold, constraints pink and ringed, the held, hovered and current one larger). */
function drawChannel(ctx: CanvasRenderingContext2D, t: TimeAxis, b: LaneBox, channel: number, marks: Marks): void {
  const colour = AXIS_COLOURS[b.lane.axes[channel]] ?? '#ccc';
  const same = (p: PointRef | null, f: number) => !!p && p.lane === b.lane.kind && p.channel === channel && p.frame === f;
  ctx.strokeStyle = colour;
  ctx.lineWidth = 1.5;
  ctx.beginPath();
  visibleFrames(t, 1).forEach((f, n) => {
    const v = marks.at(b.lane, f);
    if (!v) return;
    if (n === 0) ctx.moveTo(xOf(t, f), yOf(b, v[channel]));
    else ctx.lineTo(xOf(t, f), yOf(b, v[channel]));
  });
  ctx.stroke();
  ctx.lineWidth = 1;
  for (const f of visibleFrames(t)) {
    const v = marks.at(b.lane, f);
    if (!v) continue;
    const [x, y] = [xOf(t, f), yOf(b, v[channel])];
    const held = same(marks.held, f);
    const constrained = b.lane.constrained.has(f);
    ctx.fillStyle = marks.keyframes.has(f) ? '#ffd166' : constrained || held ? '#f472b6' : colour;
    ctx.beginPath();
    ctx.arc(x, y, held || same(marks.hover, f) ? 5 : f === marks.frame ? 4 : 2.6, 0, Math.PI * 2);
    ctx.fill();
    if (constrained) {
      ctx.strokeStyle = '#f472b6';
      ctx.beginPath();
      ctx.arc(x, y, 6, 0, Math.PI * 2);
      ctx.stroke();
    }
  }
}

/** The lane's name in its top-left corner, its axes in their colours. */
function drawTitle(ctx: CanvasRenderingContext2D, t: TimeAxis, b: LaneBox): void {
  ctx.font = '600 10px system-ui, sans-serif';
  ctx.textAlign = 'left';
  let x = t.left + 6;
  for (const a of b.lane.axes) {
    ctx.fillStyle = AXIS_COLOURS[a] ?? '#ccc';
    ctx.fillText(a, x, b.top + 11);
    x += ctx.measureText(a).width + 3;
  }
  ctx.fillStyle = '#8b929c';
  ctx.fillText(`${b.lane.joint} ${TITLES[b.lane.kind]} (${b.lane.unit === 'deg' ? 'deg' : 'm'})`, x + 3, b.top + 11);
}

/** Frame numbers along the bottom, at a round step that keeps them apart. */
export function drawFrameNumbers(ctx: CanvasRenderingContext2D, t: TimeAxis, y: number): void {
  const step = [1, 2, 5, 10, 20, 50, 100, 200, 500, 1000].find((s) => t.span.size / s <= (t.right - t.left) / 30) ?? 2000;
  ctx.font = '10px system-ui, sans-serif';
  ctx.textAlign = 'center';
  ctx.fillStyle = '#8b929c';
  for (const f of visibleFrames(t)) if (f % step === 0) ctx.fillText(String(f), xOf(t, f), y);
}

/** The value of the point being dragged, or else hovered, beside it. */
export function drawLabel(ctx: CanvasRenderingContext2D, t: TimeAxis, b: LaneBox, p: PointRef, v: Vec3, width: number): void {
  const value = b.lane.unit === 'deg' ? `${(v[p.channel] * DEG).toFixed(1)}°` : `${v[p.channel].toFixed(3)} m`;
  const text = `${b.lane.axes[p.channel]} ${value} · frame ${p.frame}`;
  ctx.font = '10px system-ui, sans-serif';
  const w = ctx.measureText(text).width;
  const x = Math.min(xOf(t, p.frame) + 8, width - w - 14);
  const y = Math.max(yOf(b, v[p.channel]) - 10, b.top + 10);
  ctx.textAlign = 'left';
  ctx.fillStyle = 'rgba(20,22,26,.9)';
  ctx.fillRect(x - 4, y - 11, w + 8, 15);
  ctx.fillStyle = '#fff';
  ctx.fillText(text, x, y);
}
