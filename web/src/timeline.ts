import { api } from './api';
import { initPlayback, togglePlay } from './playback';
import { edit, endPreview, newDragId, report, restEdit, setFrame } from './session';
import { signals } from './signals';
import { frames, state } from './state';

/** The track's margin left and right of the first and last frame (CSS pixels). */
const PAD = 10;

function setText(element: HTMLElement, text: string): void {
  if (element.textContent !== text) element.textContent = text;
}

function $(id: string): HTMLElement {
  return document.getElementById(id)!;
}

/** A contact marked over a range of frames by Shift-dragging along the track (Alt: "free"). */
interface Marking {
  foot: string;
  contact: boolean;
  drag: string;
  from: number;
  to: number;
  sent: Set<number>;
}

/** The Shift-drag in progress, drawn over the track. */
let marking: Marking | null = null;

/** Keyframes selected on the track (Shift-click adds or removes one); dragging one moves them all. */
let selectedKeys = new Set<number>();

/** A drag of keyframe markers (retiming) or of the end marker (the shot's length), drawn as a ghost
 * until the release sends it: one edit, one undo step. */
type Handle = { kind: 'keys'; keys: number[]; from: number; by: number } | { kind: 'end'; x0: number; n0: number; to: number };
let handle: Handle | null = null;

/** The rows of the track: frame numbers above, keyframe markers from KEY_TOP down to KEY_BOTTOM. */
const KEY_TOP = 11;
const KEY_BOTTOM = 27;
/** How near (CSS pixels) a press must be to a marker to take it. */
const GRAB = 6;

function frameAtX(track: HTMLCanvasElement, x: number, n = frames()): number {
  return Math.round(((x - PAD) / Math.max(1, track.clientWidth - 2 * PAD)) * (n - 1));
}

function xOfFrame(track: HTMLCanvasElement, f: number, n = frames()): number {
  return PAD + (f / Math.max(1, n - 1)) * (track.clientWidth - 2 * PAD);
}

/** The keyframe whose marker is under (x, y), or null. */
function keyAt(track: HTMLCanvasElement, x: number, y: number): number | null {
  if (y < KEY_TOP || y > KEY_BOTTOM) return null;
  let best: number | null = null;
  for (const k of state.session?.project.keyframes ?? []) {
    const d = Math.abs(xOfFrame(track, k.frame) - x);
    if (d <= GRAB && (best === null || d < Math.abs(xOfFrame(track, best) - x))) best = k.frame;
  }
  return best;
}

/** The keys a retiming drag moves: the selection when it holds the pressed key, else that key. */
function keysToMove(pressed: number): number[] {
  const keys = new Set((state.session?.project.keyframes ?? []).map((k) => k.frame));
  selectedKeys = new Set([...selectedKeys].filter((f) => keys.has(f)));
  if (!selectedKeys.has(pressed)) selectedKeys = new Set([pressed]);
  return [...selectedKeys].sort((a, b) => a - b);
}

/** The offset a drag of `keys` may take: every key stays strictly between the first and last frame. */
function clampOffset(keys: number[], by: number): number {
  const last = frames() - 1;
  return Math.max(1 - keys[0], Math.min(last - 1 - keys[keys.length - 1], by));
}

function drawKey(ctx: CanvasRenderingContext2D, x: number, fill: string, stroke?: string): void {
  ctx.fillStyle = fill;
  ctx.beginPath();
  ctx.moveTo(x, 13);
  ctx.lineTo(x + 5, 19);
  ctx.lineTo(x, 25);
  ctx.lineTo(x - 5, 19);
  ctx.closePath();
  ctx.fill();
  if (stroke) {
    ctx.strokeStyle = stroke;
    ctx.stroke();
  }
}

/** The shot's end marker (drag it to change the length), and the ghost of a drag in progress. */
function drawHandles(ctx: CanvasRenderingContext2D, xOf: (f: number) => number, h: number): void {
  const n = frames();
  ctx.fillStyle = '#8b929c';
  ctx.fillRect(xOf(n - 1) + 6, 8, 2, h - 8);
  if (handle?.kind === 'keys') {
    for (const k of handle.keys) drawKey(ctx, xOf(k + handle.by), 'rgba(255, 209, 102, 0.55)', '#ffffff');
  } else if (handle?.kind === 'end') {
    // a longer shot's end lies past the track until the release rescales it: shown at the edge
    const x = Math.min(xOf(handle.to - 1), ctx.canvas.clientWidth - 8);
    ctx.fillStyle = 'rgba(255, 255, 255, 0.8)';
    ctx.fillRect(x + 6, 0, 2, h);
    ctx.textAlign = 'right';
    ctx.fillText(`${handle.to} frames`, x + 2, 10);
    ctx.textAlign = 'center';
  }
}

/** Frame ticks, constraint and keyframe markers, the range being marked and the playhead. */
function drawTrack(track: HTMLCanvasElement): void {
  // rasterised on the CPU (willReadFrequently): without a GPU, Chromium's accelerated 2D canvas
  // goes through software WebGL, which costs a drag's frames more than drawing this small canvas
  const ctx = track.getContext('2d', { willReadFrequently: true })!;
  const dpr = window.devicePixelRatio || 1;
  const w = track.clientWidth;
  const h = track.clientHeight;
  if (track.width !== Math.round(w * dpr) || track.height !== Math.round(h * dpr)) {
    track.width = Math.round(w * dpr);
    track.height = Math.round(h * dpr);
  }
  ctx.setTransform(dpr, 0, 0, dpr, 0, 0);
  ctx.clearRect(0, 0, w, h);
  ctx.fillStyle = '#1c1e22';
  ctx.fillRect(0, 0, w, h);
  const n = frames();
  if (n < 2) return;
  const xOf = (f: number) => xOfFrame(track, f, n);
  const every = Math.max(1, Math.ceil(n / Math.max(1, (w - 2 * PAD) / 40)));
  const step = [1, 2, 5, 10, 20, 50, 100, 200, 500].find((s) => s >= every) ?? 1000;
  ctx.font = '10px system-ui, sans-serif';
  ctx.textAlign = 'center';
  for (let f = 0; f < n; f++) {
    const x = Math.round(xOf(f)) + 0.5;
    const major = f % step === 0;
    ctx.strokeStyle = major ? '#4a5059' : '#30343a';
    ctx.beginPath();
    ctx.moveTo(x, major ? 12 : 18);
    ctx.lineTo(x, h);
    ctx.stroke();
    if (major) {
      ctx.fillStyle = '#8b929c';
      ctx.fillText(String(f), x, 10);
    }
  }
  const project = state.session?.project;
  for (const c of project?.constraints ?? []) {
    ctx.fillStyle = c.contact !== undefined ? '#3ddc84' : '#f472b6';
    ctx.fillRect(xOf(c.frame) - 1.5, h - 5, 3, 3);
  }
  for (const k of project?.keyframes ?? []) {
    const moving = handle?.kind === 'keys' && handle.keys.includes(k.frame);
    drawKey(ctx, xOf(k.frame), moving ? 'rgba(255, 209, 102, 0.3)' : '#ffd166', selectedKeys.has(k.frame) ? '#ffffff' : undefined);
  }
  drawHandles(ctx, xOf, h);
  if (marking) {
    const [a, b] = [Math.min(marking.from, marking.to), Math.max(marking.from, marking.to)];
    ctx.fillStyle = marking.contact ? 'rgba(61, 220, 132, 0.35)' : 'rgba(244, 114, 182, 0.35)';
    ctx.fillRect(xOf(a) - 3, 12, xOf(b) - xOf(a) + 6, h - 12);
  }
  const x = xOf(state.frame);
  ctx.strokeStyle = '#4aa3ff';
  ctx.lineWidth = 2;
  ctx.beginPath();
  ctx.moveTo(x, 0);
  ctx.lineTo(x, h);
  ctx.stroke();
  ctx.lineWidth = 1;
}

/** Press on the track: the end marker or a keyframe marker starts a drag (Shift on a key selects
 * it instead), Shift elsewhere marks contacts, anything else scrubs. */
function press(track: HTMLCanvasElement, e: PointerEvent, startMarking: (frame: number) => void): boolean {
  const frame = frameAtX(track, e.offsetX);
  const n = frames();
  const key = keyAt(track, e.offsetX, e.offsetY);
  const inner = key !== null && key !== 0 && key !== n - 1;
  if (e.shiftKey && inner) {
    if (!selectedKeys.delete(key)) selectedKeys.add(key);
    drawTrack(track);
    return false;
  }
  if (e.shiftKey) {
    startMarking(frame);
    return false;
  }
  if (key === n - 1 || (e.offsetY >= KEY_TOP && e.offsetX > xOfFrame(track, n - 1) + 3)) {
    handle = { kind: 'end', x0: e.offsetX, n0: n, to: n };
  } else if (inner) {
    handle = { kind: 'keys', keys: keysToMove(key), from: key, by: 0 };
  } else {
    selectedKeys.clear();
  }
  setFrame(key ?? frame);
  drawTrack(track);
  return handle === null;
}

/** Follow the pointer with the drag of a handle (keys by whole frames, the end by the old scale). */
function moveHandle(track: HTMLCanvasElement, x: number): void {
  if (handle?.kind === 'keys') {
    handle.by = clampOffset(handle.keys, frameAtX(track, x) - handle.from);
  } else if (handle?.kind === 'end') {
    const perFrame = (track.clientWidth - 2 * PAD) / Math.max(1, handle.n0 - 1);
    handle.to = Math.max(2, handle.n0 + Math.round((x - handle.x0) / perFrame));
  }
  drawTrack(track);
}

/** Send the drag's one edit: the keys retimed together (live), or the shot's new length (REST). */
function releaseHandle(track: HTMLCanvasElement): void {
  const h = handle;
  handle = null;
  drawTrack(track);
  if (h?.kind === 'keys' && h.by !== 0) {
    edit({ op: 'move_keyframes', moves: h.keys.map((f) => ({ frame: f, to: f + h.by })) });
    selectedKeys = new Set(h.keys.map((f) => f + h.by));
    setFrame(h.from + h.by);
    const what = h.keys.length === 1 ? `keyframe ${h.from}` : `${h.keys.length} keyframes`;
    report(`moved ${what} by ${h.by > 0 ? '+' : ''}${h.by} frame${Math.abs(h.by) === 1 ? '' : 's'}`);
  } else if (h?.kind === 'end' && h.to !== h.n0) {
    restEdit((id) => api.setFrames(id, h.to), `make the shot ${h.to} frames long`, `shot length: ${h.to} frames`);
  }
}

/** Scrubbing; dragging keyframe markers (retiming, Shift-click selects several) and the end marker
 * (the shot's length); Shift-drag elsewhere along the track: the selected foot planted (Alt-Shift:
 * free) over the frames the pointer passes. Each drag is one undo step. */
function initTrack(track: HTMLCanvasElement): void {
  let scrubbing = false;
  /** Mark every frame from the drag's start to ``to`` not yet sent (a fast drag skips frames). */
  const markTo = (to: number) => {
    if (!marking) return;
    marking.to = to;
    const [a, b] = [Math.min(marking.from, to), Math.max(marking.from, to)];
    for (let f = a; f <= b; f++) {
      if (marking.sent.has(f)) continue;
      marking.sent.add(f);
      edit({ op: 'set_constraint', frame: f, joint: marking.foot, contact: marking.contact, drag: marking.drag });
    }
    drawTrack(track);
  };
  const startMarking = (frame: number, alt: boolean) => {
    const foot = state.selectedJoint;
    if (!foot || !state.info?.feet.includes(foot)) {
      report(`select a foot (${state.info?.feet.join(' or ') ?? 'none'}) to mark its contact over frames`, true);
      return;
    }
    marking = { foot, contact: !alt, drag: newDragId(), from: frame, to: frame, sent: new Set() };
    markTo(frame);
  };
  track.addEventListener('pointerdown', (e) => {
    track.setPointerCapture(e.pointerId);
    scrubbing = press(track, e, (frame) => startMarking(frame, e.altKey));
  });
  track.addEventListener('pointermove', (e) => {
    if (marking) markTo(frameAtX(track, e.offsetX));
    else if (handle) moveHandle(track, e.offsetX);
    else if (scrubbing) setFrame(frameAtX(track, e.offsetX));
  });
  track.addEventListener('pointerup', () => {
    scrubbing = false;
    if (handle) releaseHandle(track);
    if (marking) {
      const m = marking;
      marking = null;
      const [a, b] = [Math.min(m.from, m.to), Math.max(m.from, m.to)];
      report(`${m.foot} ${m.contact ? 'planted' : 'free'} over frames ${a}-${b}`);
      endPreview();
      drawTrack(track);
    }
  });
}

/** Play/pause (the clock is playback.ts), scrubbing, frame counter, loop, fps and shot length;
 * keyframes and constraints as markers; contacts marked over a range (initTrack). */
export function initTimeline(): void {
  const track = $('timeline-track') as HTMLCanvasElement;
  const play = $('play') as HTMLButtonElement;
  const counter = $('frame-counter');
  const loop = $('loop') as HTMLInputElement;
  const length = $('frames') as HTMLInputElement;
  const fps = $('fps');

  const update = () => {
    const n = frames();
    setText(counter, `${state.frame} / ${Math.max(0, n - 1)}`);
    setText(fps, state.info ? `${state.info.fps} fps` : '');
    if (document.activeElement !== length && length.value !== String(n)) length.value = String(n);
    setText(play, state.playing ? '❚❚' : '▶');
    play.classList.toggle('active', state.playing);
    drawTrack(track);
  };

  initTrack(track);
  play.addEventListener('click', () => togglePlay());
  loop.addEventListener('change', () => {
    state.loop = loop.checked;
  });
  length.addEventListener('change', () => {
    const n = Math.round(Number(length.value));
    if (!Number.isFinite(n) || n < 2 || n === frames()) {
      length.value = String(frames());
      return;
    }
    restEdit((id) => api.setFrames(id, n), `make the shot ${n} frames long`, `shot length: ${n} frames`).then((done) => {
      if (!done) length.value = String(frames());
    });
  });

  new ResizeObserver(() => drawTrack(track)).observe(track);
  for (const s of [signals.frameChanged, signals.projectChanged, signals.sessionOpened, signals.playingChanged]) s.add(update);
  initPlayback();
}
