import { setCurveJoints } from './session';
import { signals } from './signals';
import { MAX_CURVES, state } from './state';

/** Which joints show a neural motion curve: up to four, since more clutter the view (paper, sec. 6). */
export function initCurveJoints(): void {
  const box = document.getElementById('curve-joints')!;
  const render = () => {
    const full = state.curveJoints.length >= MAX_CURVES;
    box.replaceChildren(...(state.info?.joints ?? []).map((joint) => {
      const on = state.curveJoints.includes(joint);
      const label = document.createElement('label');
      label.className = on ? 'on' : full ? 'off' : '';
      label.dataset.testid = `curve-${joint}`;
      const input = document.createElement('input');
      input.type = 'checkbox';
      input.checked = on;
      input.disabled = !on && full;
      input.addEventListener('change', () => {
        setCurveJoints(input.checked ? [...state.curveJoints, joint] : state.curveJoints.filter((j) => j !== joint));
      });
      label.append(input, joint);
      return label;
    }));
  };
  signals.sessionOpened.add(render);
  signals.curveJointsChanged.add(render);
}
