import { fail, restEdit, setFrame } from './session';
import { api } from './api';
import { signals } from './signals';
import { frames, state } from './state';

function setText(element: HTMLElement, text: string): void {
  if (element.textContent !== text) element.textContent = text;
}

function $(id: string): HTMLElement {
  return document.getElementById(id)!;
}

/** Play/pause, scrubbing, frame counter, loop, fps and shot length; keyframes as markers. */
export function initTimeline(): void {
  const track = $('timeline-track') as HTMLCanvasElement;
  const play = $('play') as HTMLButtonElement;
  const counter = $('frame-counter');
  const loop = $('loop') as HTMLInputElement;
  const length = $('frames') as HTMLInputElement;
  const fps = $('fps');
  const ctx = track.getContext('2d')!;
  const PAD = 10;

  const frameAtX = (x: number) => {
    const n = frames();
    return Math.round(((x - PAD) / Math.max(1, track.clientWidth - 2 * PAD)) * (n - 1));
  };

  const draw = () => {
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
    const x = xOf(state.frame);
    ctx.strokeStyle = '#4aa3ff';
    ctx.lineWidth = 2;
    ctx.beginPath();
    ctx.moveTo(x, 0);
    ctx.lineTo(x, h);
    ctx.stroke();
    ctx.lineWidth = 1;
  };

  const update = () => {
    const n = frames();
    setText(counter, `${state.frame} / ${Math.max(0, n - 1)}`);
    setText(fps, state.info ? `${state.info.fps} fps` : '');
    if (document.activeElement !== length && length.value !== String(n)) length.value = String(n);
    setText(play, state.playing ? '❚❚' : '▶');
    play.classList.toggle('active', state.playing);
    draw();
  };

  let scrubbing = false;
  track.addEventListener('pointerdown', (e) => {
    scrubbing = true;
    track.setPointerCapture(e.pointerId);
    setFrame(frameAtX(e.offsetX));
  });
  track.addEventListener('pointermove', (e) => {
    if (scrubbing) setFrame(frameAtX(e.offsetX));
  });
  track.addEventListener('pointerup', () => {
    scrubbing = false;
  });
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
    restEdit((id) => api.setFrames(id, n), `shot length: ${n} frames`).catch(fail);
  });

  new ResizeObserver(draw).observe(track);
  for (const s of [signals.frameChanged, signals.projectChanged, signals.sessionOpened, signals.playingChanged]) s.add(update);
}

export function togglePlay(): void {
  state.playing = !state.playing;
  signals.playingChanged.dispatch();
}
