import { api } from './api';
import { motionToGlb } from './gltf';
import { fail, openSession, redo, report, restEdit, undo } from './session';
import { signals } from './signals';
import { state } from './state';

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

/** New shot, projects (save / open), BVH takes in, BVH and GLB out, undo and redo. */
export function initMenubar(): void {
  const name = byTestId<HTMLInputElement>('project-name');
  const list = byTestId<HTMLSelectElement>('project-list');
  const exportBvh = byTestId<HTMLAnchorElement>('export-bvh');
  const status = document.getElementById('status')!;

  const refreshProjects = async (select?: string) => {
    const { projects } = await api.projects();
    list.replaceChildren(...(projects.length ? projects.map((p) => new Option(p, p)) : [new Option('no projects', '')]));
    if (select && projects.includes(select)) list.value = select;
  };

  byTestId('new-shot').addEventListener('click', () => {
    api.newSession(30).then(openSession).then(() => report('new shot: rest pose to rest pose, 30 frames'), fail);
  });
  byTestId('save-project').addEventListener('click', async () => {
    const project = name.value.trim();
    if (!state.session || !project) return report('name the project first', true);
    try {
      await api.saveProject(project, state.session.id);
      await refreshProjects(project);
      report(`saved project '${project}'`);
    } catch (e) {
      fail(e);
    }
  });
  byTestId('load-project').addEventListener('click', async () => {
    const project = list.value;
    if (!project) return;
    try {
      await openSession(await api.openProject(project));
      name.value = project;
      report(`opened project '${project}'`);
    } catch (e) {
      fail(e);
    }
  });
  list.addEventListener('focus', () => refreshProjects(list.value).catch(fail));

  byTestId<HTMLInputElement>('import-bvh').addEventListener('change', async (e) => {
    const input = e.target as HTMLInputElement;
    const file = input.files?.[0];
    input.value = '';
    if (!file) return;
    const take = file.name.replace(/\.bvh$/i, '').replace(/[^A-Za-z0-9_-]/g, '_').replace(/^[^A-Za-z0-9]+/, '').slice(0, 64) || 'take';
    const text = await file.text();
    await restEdit((id) => api.importTake(id, take, text), `imported take '${take}': pick its frame under Keyframe`);
  });

  signals.sessionOpened.add(() => {
    if (state.session) exportBvh.href = api.exportBvhUrl(state.session.id);
  });
  byTestId('export-glb').addEventListener('click', async () => {
    if (!state.info || !state.motion) return;
    try {
      const glb = await motionToGlb(state.info, state.motion);
      download(new Blob([glb], { type: 'model/gltf-binary' }), `${name.value.trim() || 'shot'}.glb`);
      report(`exported GLB (${(glb.byteLength / 1024).toFixed(0)} kB)`);
    } catch (e) {
      fail(e);
    }
  });
  byTestId('undo').addEventListener('click', undo);
  byTestId('redo').addEventListener('click', redo);

  signals.status.add(({ text, error }) => {
    status.textContent = text;
    status.title = text;
    status.classList.toggle('error', !!error);
  });
  refreshProjects().catch(fail);
}
