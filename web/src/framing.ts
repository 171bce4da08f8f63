import { Box3, Vector3 } from 'three';
import { signals } from './signals';
import { jointIndex, state } from './state';
import type { Viewport } from './viewport';

/** The view a new shot opens with: three-quarters from the front, a little above. */
const OPENING_VIEW = new Vector3(0.75, 0.45, 0.9).normalize();
/** Room left around what is framed (1: the points touch the edges of the view). */
const MARGIN = 1.2;
/** A joint alone would fill the view: never closer than this (m). */
const NEAREST = 1.2;

/**
 * Where the camera looks: F frames the selected joint (the pose if none), Home the whole shot over
 * all its frames, and a new session, an edited take or a key from a take frame what they made. With
 * follow on, the camera keeps its place relative to the root's ground position as the frame changes.
 */
export class Framing {
  /** From the root's ground position to the orbit target, kept while following. */
  private readonly followOffset = new Vector3();

  constructor(private readonly view: Viewport) {
    signals.frameRequested.add((what) => this.frame(what));
    signals.sessionOpened.add(() => this.frame('shot', OPENING_VIEW));
    signals.followChanged.add(() => this.keepOffset());
    signals.frameChanged.add(() => this.follow());
    // orbiting or panning while following: follow from where the user put the camera
    view.controls.addEventListener('end', () => this.keepOffset());
  }

  /** The points to frame: every joint at every frame, the pose shown, or the selected joint's bones. */
  private points(what: 'selection' | 'pose' | 'shot'): Vector3[] {
    const pose = this.view.currentPositions() ?? [];
    const j = state.selectedJoint ? jointIndex(state.selectedJoint) : -1;
    if (what === 'shot') return (state.motion?.positions ?? []).flatMap((frame) => frame.map((p) => new Vector3(...p)));
    if (what === 'pose' || j < 0 || !pose[j]) return pose;
    const parents = state.info!.parents;
    return pose.filter((_, k) => k === j || k === parents[j] || parents[k] === j);
  }

  /** Aim at the points from the current direction (or `direction`), as near as keeps them all in view. */
  frame(what: 'selection' | 'pose' | 'shot', direction?: Vector3): void {
    const points = this.points(what);
    if (!points.length) return;
    const { camera, controls } = this.view;
    const centre = new Box3().setFromPoints(points).getCenter(new Vector3());
    const back = direction?.clone() ?? camera.position.clone().sub(controls.target).normalize();
    if (!Number.isFinite(back.x) || back.lengthSq() < 0.5) back.copy(OPENING_VIEW);
    // the camera's axes for that direction: each point needs the camera at least this far back
    const right = new Vector3(0, 1, 0).cross(back);
    if (right.lengthSq() < 1e-6) right.set(1, 0, 0);
    right.normalize();
    const up = back.clone().cross(right);
    const tanV = Math.tan((camera.fov * Math.PI) / 360);
    const tanH = tanV * camera.aspect;
    let distance = 0;
    for (const p of points) {
      const d = p.clone().sub(centre);
      distance = Math.max(distance, d.dot(back) + Math.max(Math.abs(d.dot(right)) / tanH, Math.abs(d.dot(up)) / tanV));
    }
    distance = Math.max(distance * MARGIN, what === 'selection' ? NEAREST : 0.5);
    controls.target.copy(centre);
    camera.position.copy(centre).addScaledVector(back, distance);
    controls.update();
    this.keepOffset();
    this.view.invalidate();
  }

  private root(): Vector3 | null {
    return this.view.currentPositions()?.[0] ?? null;
  }

  private keepOffset(): void {
    const root = this.root();
    if (root) this.followOffset.copy(this.view.controls.target).sub(root);
  }

  /** Follow the root over the ground (not its bobbing up and down); never while a press is held. */
  private follow(): void {
    const root = this.root();
    if (!state.follow || !root || this.view.posing.pressed) return;
    const { camera, controls } = this.view;
    const move = root.add(this.followOffset).sub(controls.target).setY(0);
    controls.target.add(move);
    camera.position.add(move);
    controls.update();
    this.view.invalidate();
  }
}
