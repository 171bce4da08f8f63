import { edit, setFrame } from './session';
import { signals } from './signals';
import { FALLOFFS, state, type Constraint, type ConstraintKind, type Falloff } from './state';

const kindOf = (c: Constraint): ConstraintKind => (c.position ? 'position' : c.rotation ? 'rotation' : 'contact');

function describe(c: Constraint): string {
  if (c.position) return c.position.map((v) => v.toFixed(3)).join(', ') + ' m';
  if (c.rotation) return 'q ' + c.rotation.map((v) => v.toFixed(2)).join(', ');
  return c.contact ? 'planted' : 'free';
}

/** The constraint's area of influence in frames; empty: it acts on the whole window. */
function radiusInput(c: Constraint, kind: ConstraintKind): HTMLInputElement {
  const input = document.createElement('input');
  input.type = 'number';
  input.min = '0';
  input.step = '1';
  input.placeholder = 'all';
  input.className = 'radius';
  input.dataset.testid = 'constraint-radius';
  input.title = 'Area of influence: frames farther than this from the constraint keep the motion they have without it (empty: the whole window)';
  input.value = c.radius === undefined ? '' : String(c.radius);
  input.addEventListener('click', (e) => e.stopPropagation());
  input.addEventListener('change', () => {
    const text = input.value.trim();
    const radius = text === '' ? null : Number(text);
    if (radius !== null && !(Number.isInteger(radius) && radius >= 0)) {
      input.value = c.radius === undefined ? '' : String(c.radius);
      return;
    }
    edit({ op: 'set_radius', frame: c.frame, joint: c.joint, kind, radius });
  });
  return input;
}

/** How the area of influence fades out: smooth (a raised cosine), linear, or constant (held whole up to its edge). */
function falloffSelect(c: Constraint, kind: ConstraintKind): HTMLSelectElement {
  const select = document.createElement('select');
  select.className = 'falloff';
  select.dataset.testid = 'constraint-falloff';
  select.title = 'Falloff of the area of influence: smooth eases the effect out to the radius, linear fades it '
    + 'evenly, constant keeps it whole up to the radius and none beyond (no effect without a radius)';
  select.append(...FALLOFFS.map((f) => new Option(f, f)));
  select.value = c.falloff ?? 'smooth';
  select.addEventListener('click', (e) => e.stopPropagation());
  select.addEventListener('change', () => {
    edit({ op: 'set_falloff', frame: c.frame, joint: c.joint, kind, falloff: select.value as Falloff });
  });
  return select;
}

function deleteButton(c: Constraint, kind: ConstraintKind): HTMLButtonElement {
  const remove = document.createElement('button');
  remove.textContent = '×';
  remove.title = 'Delete this constraint';
  remove.dataset.testid = 'constraint-delete';
  remove.addEventListener('click', (e) => {
    e.stopPropagation();
    edit({ op: 'remove_constraint', frame: c.frame, joint: c.joint, kind });
  });
  return remove;
}

/** A row of the list; clicking it goes to the constraint's frame. */
function constraintItem(c: Constraint): HTMLLIElement {
  const kind = kindOf(c);
  const li = document.createElement('li');
  li.dataset.testid = 'constraint';
  li.dataset.frame = String(c.frame);
  li.dataset.joint = c.joint;
  li.dataset.kind = kind;
  li.classList.toggle('here', c.frame === state.frame);
  li.innerHTML = `<span class="frame">${c.frame}</span><span class="kind"></span><span class="what"></span>`;
  li.querySelector('.kind')!.textContent = kind;
  const what = li.querySelector('.what') as HTMLElement;
  what.textContent = `${c.joint}  ${describe(c)}`;
  what.title = what.textContent;
  li.append(radiusInput(c, kind), falloffSelect(c, kind), deleteButton(c, kind));
  li.addEventListener('click', () => setFrame(c.frame));
  return li;
}

function renderList(list: HTMLElement, count: HTMLElement): void {
  const all = [...(state.session?.project.constraints ?? [])].sort((a, b) => a.frame - b.frame || a.joint.localeCompare(b.joint));
  count.textContent = all.length ? `(${all.length})` : '';
  if (!all.length) {
    const li = document.createElement('li');
    li.className = 'empty';
    li.textContent = 'None yet: drag a curve sphere or a graph-editor point.';
    list.replaceChildren(li);
    return;
  }
  list.replaceChildren(...all.map(constraintItem));
}

/** A foot's contact at the current frame: auto (the generated one, shown), planted or free. */
function contactRow(foot: string, given: Constraint | undefined, generated: number | undefined): HTMLDivElement {
  const row = document.createElement('div');
  row.className = 'row';
  const label = document.createElement('label');
  label.textContent = foot;
  const select = document.createElement('select');
  select.dataset.testid = `contact-${foot}`;
  select.append(
    new Option(`auto${generated === undefined ? '' : ` (${generated > 0.5 ? 'planted' : 'free'})`}`, 'auto'),
    new Option('planted', 'true'),
    new Option('free', 'false'),
  );
  select.value = given ? String(given.contact) : 'auto';
  select.addEventListener('change', () => {
    if (select.value === 'auto') edit({ op: 'remove_constraint', frame: state.frame, joint: foot, kind: 'contact' });
    else edit({ op: 'set_constraint', frame: state.frame, joint: foot, contact: select.value === 'true' });
  });
  row.append(label, select);
  return row;
}

function contactsRenderer(contacts: HTMLElement): () => void {
  let contactsShown = '';
  return () => {
    const feet = state.info?.feet ?? [];
    const constraints = state.session?.project.constraints ?? [];
    const generated = state.motion?.contacts[state.frame] ?? [];
    // replies stream in during a drag: rebuild the controls only when what they say changes
    const shown = JSON.stringify([state.frame, generated.map((p) => p > 0.5),
      constraints.filter((c) => c.frame === state.frame && c.contact !== undefined)]);
    if (shown === contactsShown) return;
    contactsShown = shown;
    contacts.replaceChildren(...feet.map((foot, i) => {
      const given = constraints.find((c) => c.frame === state.frame && c.joint === foot && c.contact !== undefined);
      return contactRow(foot, given, generated[i]);
    }));
  };
}

function historyRenderer(): () => void {
  const undo = document.querySelector('[data-testid=undo]') as HTMLButtonElement;
  const redo = document.querySelector('[data-testid=redo]') as HTMLButtonElement;
  return () => {
    undo.disabled = !state.session?.can_undo;
    redo.disabled = !state.session?.can_redo;
  };
}

/** Every constraint of the shot, with its area of influence, its falloff and a delete button; the feet's contacts at the current frame. */
export function initConstraintsPanel(): void {
  const list = document.getElementById('constraint-list')!;
  const count = document.getElementById('constraint-count')!;
  const renderContacts = contactsRenderer(document.getElementById('contacts')!);
  const renderHistory = historyRenderer();

  signals.projectChanged.add(() => {
    renderList(list, count);
    renderContacts();
    renderHistory();
  });
  signals.motionChanged.add(() => {
    renderContacts();
    renderHistory();
  });
  signals.frameChanged.add(() => {
    renderContacts();
    for (const li of list.querySelectorAll<HTMLElement>('li[data-frame]')) li.classList.toggle('here', li.dataset.frame === String(state.frame));
  });
}
