import { api } from './api';
import { copyPose, insertKey, pastePose, poseFromTake } from './blocking';
import { restEdit } from './session';
import { signals } from './signals';
import { frames, keyframeAt, state } from './state';
import { initTakeBrowser } from './take-browser';

/** Keys at the current frame: add one from the pose shown, remove one, copy and paste poses, or take a
 * pose from an imported take (the take browser: its frames scrubbed with a preview); and editing mode, where the shot is a take that constraints edit. */
export function initKeyframes(): void {
  const add = document.querySelector('[data-testid=key-add]') as HTMLButtonElement;
  const remove = document.querySelector('[data-testid=key-remove]') as HTMLButtonElement;
  const fromTake = document.querySelector('[data-testid=key-from-take]') as HTMLButtonElement;
  const keepRoot = document.querySelector('[data-testid=keep-take-root]') as HTMLInputElement;
  const takes = document.getElementById('take-list') as HTMLSelectElement;
  const takeFrame = document.getElementById('take-frame') as HTMLInputElement;
  const takeSlider = document.querySelector('[data-testid=take-slider]') as HTMLInputElement;
  const info = document.getElementById('selection-info')!;
  const editTake = document.querySelector('[data-testid=edit-take]') as HTMLButtonElement;
  const stopEditing = document.querySelector('[data-testid=stop-editing]') as HTMLButtonElement;
  const editingInfo = document.getElementById('editing-info')!;
  const editTitle = editTake.title;

  add.addEventListener('click', insertKey);
  document.querySelector('[data-testid=pose-copy]')!.addEventListener('click', copyPose);
  document.querySelector('[data-testid=pose-paste]')!.addEventListener('click', pastePose);
  remove.addEventListener('click', () => {
    const f = state.frame;
    restEdit((id) => api.removeKeyframe(id, f), `remove keyframe ${f}`, `keyframe ${f} removed`);
  });
  fromTake.addEventListener('click', () => {
    if (takes.value) poseFromTake(takes.value, Math.round(Number(takeSlider.value)), keepRoot.checked);
  });
  takes.addEventListener('change', () => update());
  editTake.addEventListener('click', async () => {
    const take = takes.value;
    if (!take) return;
    const done = `editing '${take}': drag its curves, the rest of the take is kept`;
    if (await restEdit((id) => api.editTake(id, take), `edit the take '${take}'`, done)) signals.frameRequested.dispatch('shot');
  });
  stopEditing.addEventListener('click', () => restEdit((id) => api.stopEditing(id), 'leave editing mode', 'editing mode left'));

  const update = () => {
    const f = state.frame;
    const key = keyframeAt(f);
    const last = frames() - 1;
    add.disabled = !!key || !state.motion;
    remove.disabled = !key || f === 0 || f === last;
    const names = Object.keys(state.session?.takes ?? {});
    if (takes.options.length !== names.length || names.some((n, i) => takes.options[i]?.value !== n)) {
      const keep = takes.value;
      takes.replaceChildren(...(names.length ? names.map((n) => new Option(`${n} (${state.session!.takes[n]} frames)`, n)) : [new Option('no takes: import a BVH', '')]));
      if (names.includes(keep)) takes.value = keep;
    }
    const length = state.session?.takes[takes.value];
    takeFrame.max = length ? String(length - 1) : '0';
    fromTake.disabled = !takes.value;
    const editing = state.session?.editing ?? null;
    editTake.disabled = !takes.value || !state.session?.can_edit;
    editTake.title = state.session?.can_edit ? editTitle : 'No editing model (SKEL-Betweener*) is loaded';
    stopEditing.disabled = !editing;
    editingInfo.hidden = !editing;
    const note = editing ? `Editing take '${editing}': constraints change it, the rest keeps its detail.` : '';
    if (editingInfo.textContent !== note) editingInfo.textContent = note;
    const joint = state.selectedJoint;
    const text = key
      ? `Frame ${f} is a keyframe: ${joint ? `rotate ${joint} with the gizmo, ` : 'click a joint to rotate it, '}drag a hand or foot (IK), or Move root.`
      : `Frame ${f} is generated: drag curve spheres or graph points to constrain it${joint ? ` (selected: ${joint})` : ''}.`;
    if (info.textContent !== text) info.textContent = text;
  };
  for (const s of [signals.frameChanged, signals.projectChanged, signals.selectionChanged, signals.motionChanged]) s.add(update);
  initTakeBrowser(); // after `update`, so the take list is current when the browser reads it
}
