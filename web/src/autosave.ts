import { api } from './api';
import { ask } from './dialog';
import { AUTOSAVE, AUTOSAVE_MARK, SAVED_AT, unsaved } from './saving';
import { editsPending, fail, sinceLastEdit } from './session';
import { signals } from './signals';
import { state, type SessionState } from './state';

/** The autosave is written this long after the last change, once edits have stopped for as long (ms). */
export const AUTOSAVE_DELAY = 2000;

let timer = 0;
/** The project text last autosaved (with its session), so an unchanged shot is not written again. */
let written = '';

function schedule(): void {
  window.clearTimeout(timer);
  if (unsaved()) timer = window.setTimeout(write, AUTOSAVE_DELAY);
}

/** Write the open shot as the reserved project, through the same endpoint as Save; never mid-drag. */
async function write(): Promise<void> {
  const s = state.session;
  if (!s || !unsaved()) return;
  if (editsPending() || sinceLastEdit() < AUTOSAVE_DELAY) return schedule();
  const text = s.id + JSON.stringify(s.project);
  if (text === written) return;
  try {
    await api.saveProject(AUTOSAVE, s.id);
    written = text;
    localStorage.setItem(AUTOSAVE_MARK, JSON.stringify({ at: Date.now(), name: state.projectName }));
  } catch (e) {
    fail(e, 'autosave the shot');
  }
}

/** Autosave the open shot a few seconds after each change while it has unsaved changes. */
export function initAutosave(): void {
  signals.projectChanged.add(schedule);
}

/** The work an autosave kept: a session opened on it, and the project it was changing. */
export interface Recovered {
  session: SessionState;
  name: string | null;
}

/** On a start with no session to resume: offer the autosave back when it is newer than the last
 * explicit save. "Not now" keeps it for the next start; "Discard" forgets it. */
export async function offerRecovery(): Promise<Recovered | null> {
  const mark = JSON.parse(localStorage.getItem(AUTOSAVE_MARK) ?? 'null') as { at: number; name: string | null } | null;
  if (!mark || mark.at <= Number(localStorage.getItem(SAVED_AT) ?? 0)) return null;
  if (!(await api.projects()).projects.includes(AUTOSAVE)) return null;
  const what = mark.name ? `the project '${mark.name}'` : 'a new shot';
  const answer = await ask(`Changes to ${what} from ${new Date(mark.at).toLocaleString()} were never saved; the autosave kept them. Recover them?`, [
    { value: 'recover', label: 'Recover' }, { value: 'discard', label: 'Discard them' }, { value: 'later', label: 'Not now' },
  ]);
  if (answer === 'discard') localStorage.removeItem(AUTOSAVE_MARK);
  if (answer !== 'recover') return null;
  return { session: await api.openProject(AUTOSAVE), name: mark.name };
}
