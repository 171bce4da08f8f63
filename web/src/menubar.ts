import { api } from './api';
import { CharacterMesh } from './character-mesh';
import { motionToGlb } from './gltf';
import { AUTOSAVE, markSaved, mayDiscard, save, saveAsAsked, unsaved } from './saving';
import { fail, openSession, redo, report, restEdit, undo } from './session';
import { signals } from './signals';
import { shownMesh, state } from './state';

/** A file's name without its extension, made a name the server takes (letters, digits, '_', '-'; at most 64). */
function fileStem(file: File, extension: RegExp, fallback: string): string {
  return file.name.replace(extension, '').replace(/[^A-Za-z0-9_-]/g, '_').replace(/^[^A-Za-z0-9]+/, '').slice(0, 64) || fallback;
}

function download(blob: Blob, name: string): void {
  const url = URL.createObjectURL(blob);
  const a = document.createElement('a');
  a.href = url;
  a.download = name;
  document.body.append(a);
  a.click();
  a.remove();
  setTimeout(() => URL.revokeObjectURL(url), 10_000);
}

const byTestId = <T extends HTMLElement>(id: string) => document.querySelector(`[data-testid=${id}]`) as T;

let replacing: Promise<void> = Promise.resolve();
/** Actions that replace the open shot (New, Open, a character) run one after another: one asked
 * for while another is still opening waits for it, so two opens cannot interleave and leave one's
 * skeleton or mesh beside the other's session. What the action opens is read when it is asked for. */
function oneAtATime(action: () => Promise<void>): void {
  replacing = replacing.then(action, action);
}

/** New, Open, Save and Save As; the project's name and whether it has unsaved changes. */
function initProjects(): void {
  const name = byTestId<HTMLInputElement>('project-name');
  const list = byTestId<HTMLSelectElement>('project-list');
  const mark = byTestId('unsaved');

  // the autosave is offered back on start, not listed among the user's projects
  const refreshProjects = async (select?: string) => {
    const projects = (await api.projects()).projects.filter((p) => p !== AUTOSAVE);
    list.replaceChildren(...(projects.length ? projects.map((p) => new Option(p, p)) : [new Option('no projects', '')]));
    if (select && projects.includes(select)) list.value = select;
  };
  const showUnsaved = () => {
    const on = unsaved();
    mark.hidden = !on;
    const title = `${on ? '• ' : ''}${state.projectName ?? 'new shot'} — Betweener`;
    if (document.title !== title) document.title = title;
  };

  byTestId('new-shot').addEventListener('click', () => oneAtATime(async () => {
    if (!(await mayDiscard())) return;
    try {
      // on a character, the new shot is on it too
      const character = state.session && state.info?.character ? (await api.sessionCharacter(state.session.id)).character : null;
      await openSession(await api.newSession(30, character));
      markSaved(null);
      report('new shot: rest pose to rest pose, 30 frames');
    } catch (e) {
      fail(e, 'start a new shot');
    }
  }));
  const openCharacter = byTestId<HTMLInputElement>('open-character');
  openCharacter.addEventListener('change', () => {
    const file = openCharacter.files?.[0];
    openCharacter.value = '';
    if (file) oneAtATime(() => openCharacterFile(file));
  });
  const openCharacterFile = async (file: File) => {
    if (!(await mayDiscard())) return;
    try {
      const source = file.name.slice(-64);
      if (/\.(glb|gltf)$/i.test(file.name)) {  // its skin's skeleton goes to the server, its mesh is drawn here
        const bytes = await file.arrayBuffer();
        const name = fileStem(file, /\.(glb|gltf)$/i, 'character');
        const { character, nodes } = await api.characterFromGltf(name, bytes);
        const s = await api.newSession(30, { ...character, source });
        state.characterMesh = await CharacterMesh.load(bytes, nodes, (await api.sessionInfo(s.id)).joints, character.gltf);
        await openSession(s);
      } else {
        state.characterMesh = null;
        await openSession(await api.newSession(30, { source, bvh: await file.text() }));
      }
      markSaved(null);
      const info = state.info!;
      report(`new shot on the character '${source}': ${info.joints.length} bones, ${Object.keys(info.character?.mapping ?? {}).length} of them the model's joints`);
    } catch (e) {
      fail(e, `open the character '${file.name}'`);
    }
  };
  byTestId('save-project').addEventListener('click', () => save(name.value.trim()));
  byTestId('save-project-as').addEventListener('click', () => saveAsAsked());
  byTestId('load-project').addEventListener('click', () => {
    const project = list.value;
    if (project) oneAtATime(() => openProject(project));
  });
  const openProject = async (project: string) => {
    if (!(await mayDiscard())) return;
    try {
      await openSession(await api.openProject(project));
      markSaved(project);
      report(`opened project '${project}'`);
    } catch (e) {
      fail(e, `open the project '${project}'`);
    }
  };
  list.addEventListener('focus', () => refreshProjects(list.value).catch((e) => fail(e, 'list the projects')));
  signals.savedChanged.add(() => {
    name.value = state.projectName ?? '';
    refreshProjects(state.projectName ?? undefined).catch((e) => fail(e, 'list the projects'));
  });
  for (const s of [signals.savedChanged, signals.projectChanged, signals.motionChanged]) s.add(showUnsaved);
  refreshProjects().catch((e) => fail(e, 'list the projects'));
}

/** Projects (initProjects), BVH takes in, BVH and GLB out, undo and redo, the status line. */
export function initMenubar(): void {
  const exportBvh = byTestId<HTMLAnchorElement>('export-bvh');
  const status = document.getElementById('status')!;
  initProjects();

  byTestId<HTMLInputElement>('import-bvh').addEventListener('change', async (e) => {
    const input = e.target as HTMLInputElement;
    const file = input.files?.[0];
    input.value = '';
    if (!file) return;
    const take = fileStem(file, /\.bvh$/i, 'take');
    const text = await file.text();
    await restEdit((id) => api.importTake(id, take, text), `import the take '${take}'`, `imported take '${take}': pick its frame under Keyframe`);
  });

  signals.sessionOpened.add(() => {
    if (state.session) exportBvh.href = api.exportBvhUrl(state.session.id);
  });
  byTestId('export-glb').addEventListener('click', async () => {
    if (!state.info || !state.motion) return;
    try {
      const mesh = shownMesh();
      const glb = mesh ? await mesh.glb(state.motion) : await motionToGlb(state.info, state.motion);
      download(new Blob([glb], { type: 'model/gltf-binary' }), `${state.projectName ?? 'shot'}.glb`);
      report(`exported GLB (${(glb.byteLength / 1024).toFixed(0)} kB)`);
    } catch (e) {
      fail(e, 'export the GLB');
    }
  });
  byTestId('undo').addEventListener('click', undo);
  byTestId('redo').addEventListener('click', redo);

  signals.status.add(({ text, error }) => {
    status.textContent = text;
    status.title = text;
    status.classList.toggle('error', !!error);
  });
}
