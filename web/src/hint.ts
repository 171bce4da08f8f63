/** localStorage: the first-run hint was dismissed, so it is not shown again. */
const DISMISSED = 'betweener.hint-dismissed';

/** A first-run hint over the viewport: what to drag and what regenerates, until dismissed once. */
export function initFirstRunHint(viewport: HTMLElement): void {
  if (localStorage.getItem(DISMISSED)) return;
  const hint = document.createElement('div');
  hint.className = 'first-run';
  hint.dataset.testid = 'first-run-hint';
  hint.innerHTML = `<p><b>Drag a coloured sphere</b> (a hand's or a foot's place at one frame): the motion between
    the keyframes regenerates to pass there. On a <b>gold keyframe</b>, click a joint to turn it, or drag a hand or
    foot to pose the limb. Space plays, F frames the selection, Home the whole shot, Ctrl+Z undoes.</p>`;
  const close = document.createElement('button');
  close.textContent = 'Got it';
  close.dataset.testid = 'first-run-dismiss';
  close.addEventListener('click', () => {
    localStorage.setItem(DISMISSED, String(Date.now()));
    hint.remove();
  });
  hint.append(close);
  viewport.append(hint);
}
