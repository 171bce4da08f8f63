// The editor's one modal dialog, in the page (window.confirm would stop the page's drawing and the
// live channel's replies while it is up): a question and its answers, optionally a name to type.
// Enter gives the first answer, Escape the last (the one that changes nothing).

export interface Choice {
  value: string;
  label: string;
}

let element: HTMLDivElement | null = null;
/** Answers the dialog that is up (null: none is). */
let settle: ((value: string) => void) | null = null;
/** The answer that changes nothing, given when the dialog is replaced by another. */
let cancel = '';

function build(): HTMLDivElement {
  const modal = document.createElement('div');
  modal.className = 'modal';
  modal.dataset.testid = 'dialog';
  modal.hidden = true;
  modal.innerHTML = '<div class="box" role="dialog" aria-modal="true"><p data-testid="dialog-text"></p>'
    + '<input data-testid="dialog-name" spellcheck="false" hidden><div class="buttons"></div></div>';
  document.body.append(modal);
  // captured before the editor's shortcuts, so Enter and Escape answer the dialog and nothing else
  window.addEventListener('keydown', (e) => {
    if (modal.hidden || (e.key !== 'Enter' && e.key !== 'Escape')) return;
    e.preventDefault();
    e.stopPropagation();
    const buttons = modal.querySelectorAll<HTMLButtonElement>('.buttons button');
    buttons[e.key === 'Enter' ? 0 : buttons.length - 1]?.click();
  }, true);
  return modal;
}

export function dialogOpen(): boolean {
  return !!element && !element.hidden;
}

function show(text: string, choices: Choice[], name: string | null): Promise<string> {
  element ??= build();
  settle?.(cancel);
  cancel = choices[choices.length - 1].value;
  const modal = element;
  modal.querySelector('[data-testid=dialog-text]')!.textContent = text;
  const input = modal.querySelector('input')!;
  input.hidden = name === null;
  input.value = name ?? '';
  modal.querySelector('.buttons')!.replaceChildren(...choices.map((c, i) => {
    const button = document.createElement('button');
    button.textContent = c.label;
    button.dataset.testid = `dialog-${c.value}`;
    button.classList.toggle('active', i === 0);
    button.addEventListener('click', () => settle?.(c.value));
    return button;
  }));
  modal.hidden = false;
  (name === null ? modal.querySelector<HTMLButtonElement>('.buttons button')! : input).focus();
  if (name !== null) input.select();
  return new Promise((done) => {
    settle = (value) => {
      settle = null;
      modal.hidden = true;
      done(value);
    };
  });
}

/** Ask a question; the answer is the value of the choice taken (Escape: the last one). */
export function ask(text: string, choices: Choice[]): Promise<string> {
  return show(text, choices, null);
}

/** Ask for a name (starting from `value`); null when cancelled. */
export async function askName(text: string, value: string, confirm: string): Promise<string | null> {
  const answer = await show(text, [{ value: 'ok', label: confirm }, { value: 'cancel', label: 'Cancel' }], value);
  return answer === 'ok' ? element!.querySelector('input')!.value.trim() : null;
}
