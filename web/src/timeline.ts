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

function frameAtX(track: HTMLCanvasElement, x: number): number {
  const n = frames();
  return Math.round(((x - PAD) / Math.max(1, track.clientWidth - 2 * PAD)) * (n - 1));
}

/** Frame ticks, constraint and keyframe markers, the range being marked and the playhead. */
function drawTrack(track: HTMLCanvasElement): void {
  const ctx = track.getContext('2d')!;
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
  const xOf = (f: number) => PAD + (f / (n - 1)) * (w - 2 * PAD);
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
    const x = xOf(k.frame);
    ctx.fillStyle = '#ffd166';
    ctx.beginPath();
    ctx.moveTo(x, 13);
    ctx.lineTo(x + 5, 19);
    ctx.lineTo(x, 25);
    ctx.lineTo(x - 5, 19);
    ctx.closePath();
    ctx.fill();
  }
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

/** Scrubbing, and Shift-drag along the track: the selected foot planted (Alt-Shift: free) over
 * the frames the pointer passes, the whole range one undo step. */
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
  track.addEventListener('pointerdown', (e) => {
    track.setPointerCapture(e.pointerId);
    const frame = frameAtX(track, e.offsetX);
    if (e.shiftKey) {
      const foot = state.selectedJoint;
      if (!foot || !state.info?.feet.includes(foot)) {
        report(`select a foot (${state.info?.feet.join(' or ') ?? 'none'}) to mark its contact over frames`, true);
        return;
      }
      marking = { foot, contact: !e.altKey, drag: newDragId(), from: frame, to: frame, sent: new Set() };
      markTo(frame);
      return;
    }
    scrubbing = true;
    setFrame(frame);
  });
  track.addEventListener('pointermove', (e) => {
    if (marking) markTo(frameAtX(track, e.offsetX));
    else if (scrubbing) setFrame(frameAtX(track, e.offsetX));
  });
  track.addEventListener('pointerup', () => {
    scrubbing = false;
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
