import { api } from './api';
import { ask, askName } from './dialog';
import { editsPending, fail, report, whenIdle } from './session';
import { signals } from './signals';
import { state } from './state';

// No lost work: what was saved under which name, Save and Save As, and asking before the open shot
// is replaced while it has unsaved changes. The autosave (autosave.ts) keeps the rest.

/** The reserved project name the open shot is autosaved under; no explicit save takes it. */
export const AUTOSAVE = 'autosave';
/** localStorage: when, and for which project, the autosave was last written ({at, name}). */
export const AUTOSAVE_MARK = 'betweener.autosave';
/** localStorage: when the user last saved a project (ms since the epoch); an older autosave is not offered back. */
export const SAVED_AT = 'betweener.saved-at';
/** sessionStorage: this tab's project name and saved state, kept across a reload as its session is. */
const PROJECT_KEY = 'betweener.project';

/** Whether the shot differs from the project as opened or last saved (edits on their way count). */
export function unsaved(): boolean {
  if (!state.session) return false;
  return editsPending() || JSON.stringify(state.session.project) !== state.savedProject;
}

/** The open shot is project `name` as it is now (name null: a new shot); `saved` false: it is not
 * saved anywhere yet (work recovered from the autosave). */
export function markSaved(name: string | null, saved = true): void {
  state.projectName = name;
  state.savedProject = saved && state.session ? JSON.stringify(state.session.project) : null;
  sessionStorage.setItem(PROJECT_KEY, JSON.stringify({ name, saved: state.savedProject }));
  signals.savedChanged.dispatch();
}

/** After a reload into the same session: the name and saved state this tab had. */
export function restoreSaved(): void {
  const kept = JSON.parse(sessionStorage.getItem(PROJECT_KEY) ?? 'null') as { name: string | null; saved: string | null } | null;
  state.projectName = kept?.name ?? null;
  state.savedProject = kept?.saved ?? null;
  signals.savedChanged.dispatch();
}

/** Save the shot as project `name`: without asking over the project it was opened or saved as, after
 * asking over any other that exists. True when saved. */
export async function saveAs(name: string): Promise<boolean> {
  if (!state.session) return false;
  if (!name) {
    report('Not saved: a project needs a name.', true);
    return false;
  }
  if (name === AUTOSAVE) {
    report(`Not saved: '${AUTOSAVE}' is kept for the automatic backup; pick another name.`, true);
    return false;
  }
  try {
    if (name !== state.projectName && (await api.projects()).projects.includes(name)) {
      const answer = await ask(`A project '${name}' exists already. Replace it with this shot?`,
        [{ value: 'replace', label: `Replace '${name}'` }, { value: 'cancel', label: 'Cancel' }]);
      if (answer !== 'replace') {
        report(`Not saved: '${name}' is kept as it was.`);
        return false;
      }
    }
    // the file holds what the server has: wait for edits still on their way
    await whenIdle();
    await api.saveProject(name, state.session.id);
    localStorage.setItem(SAVED_AT, String(Date.now()));
    markSaved(name);
    report(`saved project '${name}'`);
    return true;
  } catch (e) {
    fail(e, `save the project '${name}'`);
    return false;
  }
}

/** Save As: ask for a name, starting from the current one. */
export async function saveAsAsked(): Promise<boolean> {
  const name = await askName('Save the shot as the project named:', state.projectName ?? '', 'Save');
  return name === null ? false : saveAs(name);
}

/** Save: under `name` (the menubar's, or the project's own), asked for when there is none. */
export function save(name: string | null): Promise<boolean> {
  return name ? saveAs(name) : saveAsAsked();
}

/** Before the open shot is replaced (New, Open): true when nothing would be lost, when the user has
 * saved it first, or has said to discard it. */
export async function mayDiscard(): Promise<boolean> {
  if (!unsaved()) return true;
  const what = state.projectName ? `The project '${state.projectName}'` : 'This shot';
  const answer = await ask(`${what} has unsaved changes. Save them first?`, [
    { value: 'save', label: 'Save' }, { value: 'discard', label: 'Discard changes' }, { value: 'cancel', label: 'Cancel' },
  ]);
  if (answer === 'save') return save(state.projectName);
  // work the user chose to lose is not offered back on the next start
  if (answer === 'discard') localStorage.removeItem(AUTOSAVE_MARK);
  return answer === 'discard';
}
