import { setFrame } from './session';
import { signals } from './signals';
import { frames, state } from './state';

// The frame follows the time since play was pressed rather than counting display frames, so
// playback keeps the shot's fps when drawing is slower than the display.
/** When play was pressed or the loop wrapped (ms, requestAnimationFrame's clock). */
let playStart = 0;
/** The frame shown at playStart. */
let playFrom = 0;

export function togglePlay(): void {
  state.playing = !state.playing;
  signals.playingChanged.dispatch();
}

function advance(time: number): void {
  if (!state.playing || !state.motion) return;
  const n = frames();
  let f = playFrom + Math.floor(((time - playStart) / 1000) * (state.info?.fps ?? 30));
  if (f >= n) {
    if (state.loop) {
      playFrom = 0;
      playStart = time;
      f = 0;
    } else {
      f = n - 1;
      state.playing = false;
      signals.playingChanged.dispatch();
    }
  }
  setFrame(f);
}

/** The timeline's clock: play starts from the frame shown (from the start at the last frame). */
export function initPlayback(): void {
  signals.playingChanged.add(() => {
    playStart = performance.now();
    playFrom = state.frame >= frames() - 1 ? 0 : state.frame;
  });
  signals.animationFrame.add(advance);
}
