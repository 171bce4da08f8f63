import { Object3D, type Plane, type Vector3 } from 'three';
import { TransformControls } from 'three/addons/controls/TransformControls.js';
import { fromQuaternion } from './api';
import type { SphereHit } from './curves';
import { twoBoneIk } from './ik';
import { cloneKeyframe, forwardKinematics, keyframeLocals, keyframePose } from './kinematics';
import { grabbed, type Picking } from './picking';
import { edit, endPreview, newDragId, select, setFrame } from './session';
import { signals } from './signals';
import { jointIndex, keyframeAt, state, type Keyframe, type Vec3 } from './state';
import type { Viewport } from './viewport';

/** A press on a curve sphere or a skeleton joint, and the drag it becomes once it moves. */
interface SphereDrag {
  hit: SphereHit;
  /** Faces the camera through the sphere or joint: the pointer's ray meets it where the drag is. */
  plane: Plane;
  /** From the ray's point on the plane to the sphere's centre at the press (world units). */
  offset: Vector3;
  /** The keyframe at the sphere's frame, as pressed: a drag there poses it by IK. */
  keyframe: Keyframe | null;
  startFrame: number;
  /** Pressed on a skeleton joint rather than on a curve sphere. */
  onJoint: boolean;
  id: string;
  moved: boolean;
  x: number;
  y: number;
}

interface DragCounters {
  kind: string;
  start: number;
  framesDrawn: number;
  motionsReceived: number;
  editsSent: number;
}

/**
 * Edits made by dragging in the viewport. On a keyframe the gizmo (TransformControls) turns the
 * selected joint (E) or moves the root (W), and a dragged hand or foot poses it by two-bone IK;
 * elsewhere a dragged curve sphere becomes a position constraint. A click picks a sphere's frame.
 * Every edit of a drag carries one drag id: the drag is one undo step.
 */
export class Posing {
  private readonly gizmo: TransformControls;
  /** What the gizmo is attached to: the selected joint (or the root) as posed on the keyframe. */
  private readonly proxy = new Object3D();
  private drag: SphereDrag | null = null;
  private gizmoDrag: { id: string; base: Keyframe } | null = null;
  private counters: DragCounters | null = null;

  constructor(private readonly view: Viewport, private readonly picking: Picking) {
    this.gizmo = new TransformControls(view.camera, view.renderer.domElement);
    this.gizmo.setSize(0.8);
    view.scene.add(this.proxy, this.gizmo.getHelper());
    this.gizmo.addEventListener('change', () => view.invalidate());
    this.gizmo.addEventListener('dragging-changed', (e) => {
      view.controls.enabled = !e.value;
    });
    this.gizmo.addEventListener('mouseDown', () => this.onGizmoDown());
    this.gizmo.addEventListener('objectChange', () => this.onGizmoChange());
    this.gizmo.addEventListener('mouseUp', () => this.onGizmoUp());
  }

  /** A press on a sphere or joint is held (moved or not). */
  get pressed(): boolean {
    return this.drag !== null;
  }

  // ---- keyframe posing with the gizmo ---------------------------------------------------------

  /** The keyframe at the current frame, as being edited if it is. */
  private editedKeyframe(): Keyframe | null {
    const pose = state.preview.pose;
    if (pose && pose.frame === state.frame) return pose;
    return keyframeAt(state.frame) ?? null;
  }

  /** Put the gizmo on the pose drawn (global positions [J]), or take it off where it has no use. */
  updateGizmo(positions: Vector3[]): void {
    if (this.gizmoDrag) return;
    const info = state.info!;
    const key = this.editedKeyframe();
    const joint = state.gizmoMode === 'translate' ? 0 : state.selectedJoint ? jointIndex(state.selectedJoint) : -1;
    if (!key || joint < 0 || this.drag) {
      if (this.gizmo.object) this.gizmo.detach();
      return;
    }
    const pose = forwardKinematics(info, key.root_position, keyframeLocals(info, key));
    this.proxy.position.copy(positions[joint]);
    this.proxy.quaternion.copy(pose.rotations[joint]);
    this.proxy.updateMatrixWorld();
    this.gizmo.setMode(state.gizmoMode);
    this.gizmo.setSpace(state.gizmoMode === 'rotate' ? 'local' : 'world');
    if (this.gizmo.object !== this.proxy) this.gizmo.attach(this.proxy);
  }

  private onGizmoDown(): void {
    const key = this.editedKeyframe();
    if (!key) return;
    this.gizmoDrag = { id: newDragId(), base: cloneKeyframe(key) };
    this.startCounters('gizmo');
    this.view.showGhost(state.gizmoMode === 'translate' ? state.info!.joints[state.info!.parents.indexOf(-1)] : state.selectedJoint ?? '');
  }

  private onGizmoChange(): void {
    const info = state.info;
    const drag = this.gizmoDrag;
    if (!info || !drag) return;
    const key = cloneKeyframe(drag.base);
    if (state.gizmoMode === 'translate') {
      key.root_position = this.proxy.position.toArray() as Vec3;
    } else {
      const j = jointIndex(state.selectedJoint ?? '');
      if (j < 0) return;
      const base = keyframePose(info, drag.base);
      const p = info.parents[j];
      // the gizmo turns the joint's global orientation; the keyframe holds local rotations
      const local = p < 0 ? this.proxy.quaternion.clone() : base.rotations[p].clone().invert().multiply(this.proxy.quaternion);
      key.rotations[info.joints[j]] = fromQuaternion(local.normalize());
    }
    this.sendKeyframe(key, drag.id);
  }

  private onGizmoUp(): void {
    this.gizmoDrag = null;
    this.view.hideGhost();
    this.stopCounters();
    endPreview();
  }

  private sendKeyframe(key: Keyframe, drag: string): void {
    state.preview = { pose: key };
    signals.previewChanged.dispatch();
    edit({ op: 'set_keyframe', frame: key.frame, root_position: key.root_position, rotations: key.rotations, drag });
  }

  /** The gizmo's hovered handle and the global orientation it holds (null when not shown). */
  gizmoState(): { axis: string | null; mode: string; quaternion: [number, number, number, number] } | null {
    if (!this.gizmo.object) return null;
    return { axis: this.gizmo.axis, mode: state.gizmoMode, quaternion: fromQuaternion(this.proxy.quaternion) };
  }

  // ---- dragging curve spheres and joints ------------------------------------------------------

  onPointerDown(e: PointerEvent): void {
    if (e.button !== 0 || this.gizmo.dragging) return;
    const { x, y } = this.picking.canvasPoint(e);
    this.picking.update(x, y);
    // the gizmo's handles win, but not the free-rotation ball that fills the rotate gizmo's
    // middle: curve spheres there stay grabbable
    const axis = this.gizmo.object ? this.gizmo.axis : null;
    if (axis && !(state.gizmoMode === 'rotate' && axis === 'XYZE')) return;
    let hit = grabbed(this.picking.hits);
    let onJoint = false;
    if (hit) e.stopImmediatePropagation();
    else if (axis) return;
    if (!hit) {
      // a skeleton joint: select it; a hand or foot on a keyframe can be dragged by IK
      const j = this.picking.pickJoint(x, y);
      if (j < 0) return;
      select(state.info!.joints[j]);
      hit = { joint: state.info!.joints[j], frame: state.frame, position: this.view.currentPositions()![j].clone(), pixels: 0 };
      onJoint = true;
      if (!keyframeAt(state.frame)) {
        this.view.controls.enabled = false;
        this.drag = null;
        return;
      }
    }
    const plane = this.picking.dragPlane(hit.position);
    const at = this.picking.rayPoint(x, y, plane) ?? hit.position.clone();
    const key = keyframeAt(hit.frame);
    this.drag = {
      hit, plane, offset: hit.position.clone().sub(at), keyframe: key ? cloneKeyframe(key) : null,
      startFrame: state.frame, onJoint, id: newDragId(), moved: false, x, y,
    };
    this.view.controls.enabled = false;
    this.view.renderer.domElement.setPointerCapture(e.pointerId);
    e.preventDefault();
  }

  onPointerMove(e: PointerEvent): void {
    const { x, y } = this.picking.track(e);
    const drag = this.drag;
    if (!drag) {
      if (e.buttons === 0) this.picking.update(x, y);
      return;
    }
    if (!drag.moved) {
      if (Math.hypot(x - drag.x, y - drag.y) < 3) return;
      drag.moved = true;
      // before the first edit of the drag: the ghost keeps the motion as it was
      this.view.showGhost(drag.hit.joint);
      select(drag.hit.joint);
      setFrame(drag.hit.frame);
      this.picking.hideTooltip();
      this.startCounters(drag.keyframe ? 'ik' : 'curve');
    }
    const at = this.picking.rayPoint(x, y, drag.plane);
    if (!at) return;
    const target = at.add(drag.offset);
    const id = drag.id;
    if (drag.keyframe) {
      const info = state.info!;
      const j = jointIndex(drag.hit.joint);
      const key = info.parents[j] < 0
        ? { ...cloneKeyframe(drag.keyframe), root_position: target.toArray() as Vec3 }
        : twoBoneIk(info, drag.keyframe, j, target);
      this.sendKeyframe(key, id);
    } else {
      const position = target.toArray() as Vec3;
      state.preview = { sphere: { joint: drag.hit.joint, frame: drag.hit.frame, position } };
      signals.previewChanged.dispatch();
      edit({ op: 'set_constraint', frame: drag.hit.frame, joint: drag.hit.joint, position, drag: id });
    }
    this.view.invalidate();
  }

  onPointerUp(e: PointerEvent): void {
    this.view.controls.enabled = true;
    const drag = this.drag;
    this.drag = null;
    if (!drag) return;
    const canvas = this.view.renderer.domElement;
    if (canvas.hasPointerCapture(e.pointerId)) canvas.releasePointerCapture(e.pointerId);
    if (drag.moved) {
      this.view.hideGhost();
      this.stopCounters();
      endPreview();
    } else if (!drag.onJoint) {
      // a click: pick the sphere's frame, or the next overlapping one if it already was current
      if (drag.startFrame === drag.hit.frame && this.picking.hits.length > 1) this.picking.cycle();
      else {
        select(drag.hit.joint);
        setFrame(drag.hit.frame);
      }
    }
    const { x, y } = this.picking.canvasPoint(e);
    this.picking.update(x, y);
  }

  // ---- measurements for the test hook -----------------------------------------------------------

  private startCounters(kind: string): void {
    const s = state.stats;
    this.counters = { kind, start: performance.now(), framesDrawn: s.framesDrawn, motionsReceived: s.motionsReceived, editsSent: s.editsSent };
  }

  private stopCounters(): void {
    const c = this.counters;
    if (!c) return;
    const s = state.stats;
    s.lastDrag = {
      kind: c.kind, durationMs: performance.now() - c.start, framesDrawn: s.framesDrawn - c.framesDrawn,
      motionsReceived: s.motionsReceived - c.motionsReceived, editsSent: s.editsSent - c.editsSent,
    };
    this.counters = null;
  }
}
