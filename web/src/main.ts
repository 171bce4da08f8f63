import { api } from './api';
import { initConstraintsPanel } from './constraints-panel';
import { initCurveJoints } from './curve-joints';
import { GraphEditor } from './graph';
import { initKeyframes } from './keyframes';
import { initMenubar } from './menubar';
import { togglePlay } from './playback';
import { SESSION_KEY, fail, openSession, redo, setFrame, undo } from './session';
import { signals } from './signals';
import { state, type Vec3 } from './state';
import { initTimeline } from './timeline';
import { Viewport } from './viewport';

/** Hands and feet first: the joints an animator blocks a motion with. */
function defaultCurveJoints(joints: string[]): string[] {
  const preferred = ['Hand_L', 'Hand_R', 'Foot_L', 'Foot_R'].filter((j) => joints.includes(j));
  if (preferred.length) return preferred;
  return joints.filter((j) => /hand|wrist|foot|ankle/i.test(j)).slice(0, 4);
}

function isTyping(target: EventTarget | null): boolean {
  return (target instanceof HTMLInputElement && target.type !== 'checkbox') || target instanceof HTMLSelectElement
    || target instanceof HTMLTextAreaElement;
}

/** Read-only views for browser tests (`window.__betweener`); nothing here changes the editor. */
function exposeTestHooks(viewport: Viewport, graph: GraphEditor): void {
  Object.defineProperty(window, '__betweener', {
    value: Object.freeze({
      state,
      get sessionId() {
        return state.session?.id ?? null;
      },
      get motion() {
        return state.motion;
      },
      get stats() {
        return { ...state.stats };
      },
      /** True when every edit sent has been answered. */
      get idle() {
        return state.stats.pending === 0;
      },
      /** The last frame's draw calls and triangles, and the shader programs and geometries alive. */
      get renderInfo() {
        const { render, memory, programs } = viewport.renderer.info;
        return { calls: render.calls, triangles: render.triangles, programs: programs?.length ?? 0, geometries: memory.geometries };
      },
      get gizmo() {
        return viewport.posing.gizmoState();
      },
      sphereScreen: (joint: string, frame: number) => viewport.spherePage(joint, frame),
      worldToScreen: (p: Vec3) => viewport.worldToPage(p),
      graphPointScreen: (channel: number, frame: number) => graph.pointPage(channel, frame),
      get graphLastDrop() {
        return graph.lastDrop;
      },
    }),
  });
}

async function main(): Promise<void> {
  const info = await api.info();
  state.info = info;
  state.curveJoints = defaultCurveJoints(info.joints);
  state.selectedJoint = state.curveJoints[0] ?? null;

  const viewport = new Viewport(document.getElementById('viewport')!, document.getElementById('tooltip')!);
  const graph = new GraphEditor(
    document.getElementById('graph-canvas') as HTMLCanvasElement,
    document.getElementById('graph-joint') as HTMLSelectElement,
    document.getElementById('graph-legend')!,
  );
  initTimeline();
  initCurveJoints();
  initKeyframes();
  initConstraintsPanel();
  initMenubar();

  const modeButtons = document.querySelectorAll<HTMLButtonElement>('.viewport-tools button[data-mode]');
  const setMode = (mode: 'rotate' | 'translate') => {
    state.gizmoMode = mode;
    modeButtons.forEach((b) => b.classList.toggle('active', b.dataset.mode === mode));
    viewport.invalidate();
  };
  modeButtons.forEach((b) => b.addEventListener('click', () => setMode(b.dataset.mode as 'rotate' | 'translate')));

  // shortcuts go to the editor, not to the last button or list used (Space would press it again)
  document.addEventListener('change', (e) => {
    if (e.target instanceof HTMLSelectElement) e.target.blur();
  });
  document.addEventListener('click', (e) => {
    if (e.target instanceof Element) e.target.closest('button')?.blur();
  });
  window.addEventListener('keydown', (e) => {
    const ctrl = e.ctrlKey || e.metaKey;
    const key = e.key.toLowerCase();
    if (isTyping(e.target)) return;
    if (ctrl && key === 'z') {
      e.preventDefault();
      if (e.shiftKey) redo();
      else undo();
    } else if (ctrl && key === 'y') {
      e.preventDefault();
      redo();
    } else if (ctrl) {
      return;
    } else if (e.key === 'Tab') {
      if (viewport.picking.cycle()) e.preventDefault();
    } else if (e.key === ' ') {
      e.preventDefault();
      togglePlay();
    } else if (e.key === 'ArrowLeft' || e.key === 'ArrowRight') {
      e.preventDefault();
      setFrame(state.frame + (e.key === 'ArrowLeft' ? -1 : 1));
    } else if (e.key === 'Home') setFrame(0);
    else if (e.key === 'End') setFrame(Number.MAX_SAFE_INTEGER);
    else if (key === 'e') setMode('rotate');
    else if (key === 'w') setMode('translate');
  });

  // a reload reopens this tab's session (sessionStorage is per tab), so unsaved work survives it
  const project = new URLSearchParams(location.search).get('project');
  const kept = project ? null : sessionStorage.getItem(SESSION_KEY);
  const resumed = kept ? await api.getSession(kept).catch(() => null) : null;
  await openSession(resumed ?? (project ? await api.openProject(project) : await api.newSession(30)));

  exposeTestHooks(viewport, graph);
  document.body.dataset.ready = 'true';
  signals.status.dispatch({ text: `session ${state.session?.id} · ${info.joints.length} joints · ${info.fps} fps` });
}

main().catch(fail);
