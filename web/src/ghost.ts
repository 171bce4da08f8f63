import { BufferAttribute, BufferGeometry, Group, Line, LineDashedMaterial, Vector3 } from 'three';
import { SkeletonView } from './skeleton-view';
import { state, type Info, type Vec3 } from './state';

/** What a drag started from: the dragged joint's curve and every frame's pose, as they were at the press. */
interface Before {
  joint: string;
  curve: Vec3[] | null;
  /** Global positions [T][J] of the motion before the drag. */
  poses: Vec3[][];
}

/**
 * The motion as it was before a drag, shown while the drag is held: the dragged joint's curve as a
 * faint dashed line and the pose at the current frame as a faint skeleton. Shown from the drag's
 * first move until its release; drawn only when the viewport draws.
 */
export class Ghost {
  readonly group = new Group();
  private readonly line: Line;
  private readonly body: SkeletonView;
  private before: Before | null = null;

  constructor(info: Info) {
    this.line = new Line(new BufferGeometry(), new LineDashedMaterial({
      color: 0xe8ecf2, dashSize: 0.03, gapSize: 0.02, transparent: true, opacity: 0.55, depthTest: false,
    }));
    this.line.frustumCulled = false;
    this.line.renderOrder = 1;
    this.body = new SkeletonView(info, 0xe8ecf2, 0.16);
    this.group.add(this.line, this.body.group);
    this.group.visible = false;
  }

  /** Keep the motion as it is now (before the drag's first edit) and show it. */
  show(joint: string): void {
    const m = state.motion;
    if (!m) return;
    const curve = state.curves[joint]?.positions ?? null;
    this.before = { joint, curve: curve ? curve.map((p) => [...p] as Vec3) : null, poses: m.positions.map((f) => f.map((p) => [...p] as Vec3)) };
    this.line.geometry.dispose();
    this.line.geometry = new BufferGeometry();
    const shown = !!curve && state.curveJoints.includes(joint);
    if (shown) {
      this.line.geometry.setAttribute('position', new BufferAttribute(new Float32Array(curve.flat()), 3));
      this.line.computeLineDistances();
    }
    this.line.visible = shown;
    this.group.visible = true;
  }

  hide(): void {
    this.before = null;
    this.group.visible = false;
  }

  get visible(): boolean {
    return this.before !== null;
  }

  /** Pose the ghost skeleton at the current frame, as it was before the drag. */
  update(): void {
    const b = this.before;
    if (!b || !b.poses.length) return;
    const pose = b.poses[Math.min(state.frame, b.poses.length - 1)];
    this.body.setPose(pose.map((p) => new Vector3(...p)));
  }

  /** For the test hook: what the ghost shows (null when hidden). */
  info(): { joint: string; frame: number; points: number; curve: Vec3[]; pose: Vec3[] } | null {
    const b = this.before;
    if (!b) return null;
    const frame = Math.min(state.frame, b.poses.length - 1);
    return {
      joint: b.joint, frame, points: this.line.visible ? (this.line.geometry.getAttribute('position')?.count ?? 0) : 0,
      curve: this.line.visible ? b.curve ?? [] : [], pose: b.poses[frame] ?? [],
    };
  }
}
