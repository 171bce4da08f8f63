import { api } from './api';
import { initAutosave, offerRecovery } from './autosave';
import { initConstraintsPanel } from './constraints-panel';
import { initCurveJoints } from './curve-joints';
import { GraphEditor } from './graph';
import { initFirstRunHint } from './hint';
import { initKeyframes } from './keyframes';
import { liveTimings } from './latency';
import { initMenubar } from './menubar';
import { markSaved, restoreSaved } from './saving';
import { SESSION_KEY, fail, openSession, report, useSkeleton } from './session';
import { initShortcuts } from './shortcuts';
import { takePreview } from './take-browser';
import { shownMesh, state, type GraphLane, type Vec3 } from './state';
import { initTimeline } from './timeline';
import { Viewport } from './viewport';
import { initViewportTools } from './viewport-tools';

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
      /** The glTF character's mesh, when one is drawn: its bones' world positions as drawn. */
      get characterMesh() {
        const mesh = shownMesh();
        return mesh ? { joints: mesh.joints, positions: mesh.jointPositions(), inScene: !!mesh.group.parent } : null;
      },
      get gizmo() {
        return viewport.posing.gizmoState();
      },
      /** Whether the drag ghost (the motion before the drag held) is shown. */
      get ghostVisible() {
        return viewport.ghostInfo() !== null;
      },
      /** The drag ghost: its joint, frame, the curve's point count and points, the pose it shows (null when hidden). */
      get ghost() {
        return viewport.ghostInfo();
      },
      /** The take browser's preview: the take and frame it shows, its root's and hand's world positions (null: none). */
      get takePreview() {
        return takePreview();
      },
      sphereScreen: (joint: string, frame: number) => viewport.spherePage(joint, frame),
      worldToScreen: (p: Vec3) => viewport.worldToPage(p),
      graphPointScreen: (channel: number, frame: number, lane?: GraphLane) => graph.pointPage(channel, frame, lane),
      get graphLastDrop() {
        return graph.lastDrop;
      },
      get graphView() {
        return graph.view();
      },
      /** Per live drag edit: when it was sent, its reply received and that motion drawn (latency.ts). */
      get liveTimings() {
        return liveTimings();
      },
    }),
  });
}

/**
 * The session to start with: this tab's own after a reload (sessionStorage is per tab, so unsaved
 * work survives it), a project named in the address, the autosave if the user recovers it, or a
 * new shot; and what it is saved as. Gives what the status bar should say about it, if anything.
 */
async function startSession(): Promise<string | null> {
  const project = new URLSearchParams(location.search).get('project');
  const kept = project ? null : sessionStorage.getItem(SESSION_KEY);
  const resumed = kept ? await api.getSession(kept).catch(() => null) : null;
  if (resumed) {
    await openSession(resumed);
    restoreSaved();
    return null;
  }
  const recovered = project ? null : await offerRecovery();
  await openSession(recovered?.session ?? (project ? await api.openProject(project) : await api.newSession(30)));
  markSaved(recovered ? recovered.name : project, !recovered);
  return recovered ? `recovered the autosaved changes${recovered.name ? ` to '${recovered.name}'` : ''}: save them to keep them` : null;
}

async function main(): Promise<void> {
  const info = await api.info();
  useSkeleton(info);

  const viewportElement = document.getElementById('viewport')!;
  const viewport = new Viewport(viewportElement, document.getElementById('tooltip')!);
  const graph = new GraphEditor(document.getElementById('graph')!);
  initTimeline();
  initCurveJoints();
  initKeyframes();
  initConstraintsPanel();
  initMenubar();
  initAutosave();
  initShortcuts(initViewportTools(() => viewport.invalidate()), () => viewport.picking.cycle());
  initFirstRunHint(viewportElement);

  const said = await startSession();
  exposeTestHooks(viewport, graph);
  document.body.dataset.ready = 'true';
  report(said ?? `session ${state.session?.id} · ${info.joints.length} joints · ${info.fps} fps`);
}

main().catch((e) => fail(e, 'start the editor'));
