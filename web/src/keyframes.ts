import { api } from './api';
import { edit, restEdit } from './session';
import { signals } from './signals';
import { frames, keyframeAt, state, type Vec3, type WireQuat } from './state';

/** Keys at the current frame: add one from the generated pose, remove one, or take a pose from an imported take. */
export function initKeyframes(): void {
  const add = document.querySelector('[data-testid=key-add]') as HTMLButtonElement;
  const remove = document.querySelector('[data-testid=key-remove]') as HTMLButtonElement;
  const fromTake = document.querySelector('[data-testid=key-from-take]') as HTMLButtonElement;
  const takes = document.getElementById('take-list') as HTMLSelectElement;
  const takeFrame = document.getElementById('take-frame') as HTMLInputElement;
  const info = document.getElementById('selection-info')!;

  add.addEventListener('click', () => {
    const m = state.motion;
    if (!m || !state.info) return;
    const f = state.frame;
    const rotations: Record<string, WireQuat> = {};
    m.joints.forEach((name, j) => {
      rotations[name] = [...m.rotations[f][j]] as WireQuat;
    });
    edit({ op: 'set_keyframe', frame: f, root_position: [...m.root_positions[f]] as Vec3, rotations });
  });
  remove.addEventListener('click', () => {
    const f = state.frame;
    restEdit((id) => api.removeKeyframe(id, f), `keyframe ${f} removed`);
  });
  fromTake.addEventListener('click', () => {
    const take = takes.value;
    const f = state.frame;
    const tf = Math.round(Number(takeFrame.value));
    if (!take) return;
    restEdit((id) => api.keyframeFromTake(id, f, take, tf), `frame ${f}: pose from ${take} frame ${tf}`);
  });
  takes.addEventListener('change', () => update());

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
    const joint = state.selectedJoint;
    const text = key
      ? `Frame ${f} is a keyframe: ${joint ? `rotate ${joint} with the gizmo, ` : 'click a joint to rotate it, '}drag a hand or foot (IK), or Move root.`
      : `Frame ${f} is generated: drag curve spheres or graph points to constrain it${joint ? ` (selected: ${joint})` : ''}.`;
    if (info.textContent !== text) info.textContent = text;
  };
  for (const s of [signals.frameChanged, signals.projectChanged, signals.selectionChanged, signals.motionChanged]) s.add(update);
}
