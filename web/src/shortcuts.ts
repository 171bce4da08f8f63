import { copyPose, insertKey, pastePose } from './blocking';
import { dialogOpen } from './dialog';
import { togglePlay } from './playback';
import { save, saveAsAsked } from './saving';
import { redo, select, setFrame, undo } from './session';
import { signals } from './signals';
import { state } from './state';
import type { ViewportTools } from './viewport-tools';

/** Whether a key pressed goes to a field being typed in (then it is not a shortcut). */
export function isTyping(target: EventTarget | null): boolean {
  return (target instanceof HTMLInputElement && target.type !== 'checkbox') || target instanceof HTMLSelectElement
    || target instanceof HTMLTextAreaElement;
}

/** Ctrl (Cmd) shortcuts: history, copy and paste of poses, saving. False: not one of them. */
function withCtrl(e: KeyboardEvent): boolean {
  const key = e.key.toLowerCase();
  if (key === 'z') {
    if (e.shiftKey) redo();
    else undo();
  } else if (key === 'y') redo();
  else if (key === 'c') copyPose();
  else if (key === 'v') pastePose();
  else if (key === 's') {
    if (e.shiftKey) saveAsAsked();
    else save(state.projectName);
  } else return false;
  return true;
}

/** Single keys: playback and time, the view, keys and the gizmo's mode. False: not one of them. */
function single(e: KeyboardEvent, tools: ViewportTools, cycle: () => boolean): boolean {
  const key = e.key.toLowerCase();
  if (e.key === 'Tab') return cycle();
  if (e.key === ' ') togglePlay();
  else if (e.key === 'ArrowLeft' || e.key === 'ArrowRight') {
    const step = e.key === 'ArrowLeft' ? -1 : 1;
    setFrame(e.shiftKey ? step * Number.MAX_SAFE_INTEGER : state.frame + step);
  } else if (e.key === 'Home') signals.frameRequested.dispatch('shot');
  else if (e.key === 'Escape') select(null);
  else if (key === 'f') {
    if (e.shiftKey) tools.toggleFollow();
    else signals.frameRequested.dispatch('selection');
  } else if (key === 'i') insertKey();
  else if (key === 'e') tools.setMode('rotate');
  else if (key === 'w') tools.setMode('translate');
  else return false;
  return true;
}

/** The editor's keyboard (README, Interaction). Keys go to the editor unless a field is being typed
 * in or a dialog is up; `cycle` steps through overlapping spheres (Tab). */
export function initShortcuts(tools: ViewportTools, cycle: () => boolean): void {
  // shortcuts go to the editor, not to the last button or list used (Space would press it again)
  document.addEventListener('change', (e) => {
    const t = e.target;
    if (t instanceof HTMLSelectElement || (t instanceof HTMLInputElement && t.type === 'checkbox')) t.blur();
  });
  document.addEventListener('click', (e) => {
    if (e.target instanceof Element) e.target.closest('button')?.blur();
  });
  window.addEventListener('keydown', (e) => {
    if (isTyping(e.target) || dialogOpen() || e.altKey) return;
    if (e.ctrlKey || e.metaKey ? withCtrl(e) : single(e, tools, cycle)) e.preventDefault();
  });
}
