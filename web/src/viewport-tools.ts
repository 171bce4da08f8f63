import { signals } from './signals';
import { state } from './state';

export interface ViewportTools {
  setMode(mode: 'rotate' | 'translate'): void;
  toggleFollow(): void;
}

/** The buttons over the viewport: the gizmo's mode (rotate a joint, move the root) and the follow camera. */
export function initViewportTools(invalidate: () => void): ViewportTools {
  const modeButtons = document.querySelectorAll<HTMLButtonElement>('.viewport-tools button[data-mode]');
  const follow = document.querySelector('[data-testid=follow-camera]') as HTMLInputElement;
  const setMode = (mode: 'rotate' | 'translate') => {
    state.gizmoMode = mode;
    modeButtons.forEach((b) => b.classList.toggle('active', b.dataset.mode === mode));
    invalidate();
  };
  const setFollow = (on: boolean) => {
    state.follow = on;
    follow.checked = on;
    signals.followChanged.dispatch();
  };
  modeButtons.forEach((b) => b.addEventListener('click', () => setMode(b.dataset.mode as 'rotate' | 'translate')));
  follow.addEventListener('change', () => setFollow(follow.checked));
  return { setMode, toggleFollow: () => setFollow(!state.follow) };
}
