import { Plane, Raycaster, Vector2, Vector3 } from 'three';
import type { SphereHit } from './curves';
import { select, setFrame } from './session';
import { signals } from './signals';
import { state } from './state';
import type { Viewport } from './viewport';

/** The sphere a press would take: the current frame's if it is under the pointer. */
export function grabbed(hits: readonly SphereHit[]): SphereHit | null {
  return hits.find((h) => h.frame === state.frame && h.joint === state.selectedJoint)
    ?? hits.find((h) => h.frame === state.frame) ?? hits[0] ?? null;
}

/**
 * What is under the pointer in the viewport: the curve spheres (all of them where they overlap,
 * named in the tooltip) and the skeleton's joints; and where a ray through the pointer meets a
 * drag plane. Points are canvas pixels (CSS), from the canvas's top left.
 */
export class Picking {
  private hover: { key: string; hits: SphereHit[] } = { key: '', hits: [] };
  /** Where the pointer is over the canvas, null when it is not. */
  private pointer: { x: number; y: number } | null = null;

  /** `held`: whether a press on a sphere or joint is held; the tooltip is left as it is then. */
  constructor(private readonly view: Viewport, private readonly tooltip: HTMLElement, private readonly held: () => boolean) {
    // under a still pointer the spheres change with the frame: the current one is drawn larger
    signals.frameChanged.add(() => {
      if (this.pointer) this.update(this.pointer.x, this.pointer.y);
    });
  }

  /** The spheres under the pointer, in the order Tab and repeated clicks cycle through. */
  get hits(): readonly SphereHit[] {
    return this.hover.hits;
  }

  canvasPoint(e: PointerEvent | MouseEvent): { x: number; y: number } {
    const r = this.view.renderer.domElement.getBoundingClientRect();
    return { x: e.clientX - r.left, y: e.clientY - r.top };
  }

  /** The event's canvas point, kept as where the pointer is. */
  track(e: PointerEvent): { x: number; y: number } {
    this.pointer = this.canvasPoint(e);
    return this.pointer;
  }

  leave(): void {
    this.pointer = null;
    this.show([]);
  }

  private size(): { w: number; h: number } {
    const c = this.view.renderer.domElement;
    return { w: c.clientWidth, h: c.clientHeight };
  }

  private pick(x: number, y: number): SphereHit[] {
    const { w, h } = this.size();
    this.view.camera.updateMatrixWorld();
    return this.view.curves.pick(x, y, this.view.camera, w, h);
  }

  /** The skeleton joint drawn under (x, y), if any (-1). */
  pickJoint(x: number, y: number): number {
    const positions = this.view.currentPositions();
    if (!positions) return -1;
    const { w, h } = this.size();
    let best = -1;
    let bestDistance = 10;
    positions.forEach((p, j) => {
      const v = p.clone().project(this.view.camera);
      const d = Math.hypot(((v.x + 1) / 2) * w - x, ((1 - v.y) / 2) * h - y);
      if (v.z < 1 && d < bestDistance) {
        best = j;
        bestDistance = d;
      }
    });
    return best;
  }

  /** Pick the spheres under (x, y) and name them in the tooltip. */
  update(x: number, y: number): void {
    const hits = this.pick(x, y);
    const key = hits.map((h) => `${h.joint}:${h.frame}`).sort().join(',');
    // the same spheres keep their order, so cycling walks through all of them
    if (key !== this.hover.key) this.hover = { key, hits };
    else this.hover.hits = this.hover.hits.map((old) => hits.find((h) => h.joint === old.joint && h.frame === old.frame)!);
    this.show(this.hover.hits, x, y);
  }

  hideTooltip(): void {
    this.tooltip.hidden = true;
  }

  private show(hits: SphereHit[], x = 0, y = 0): void {
    const tip = this.tooltip;
    const held = this.held();
    if (!hits.length || held) {
      if (!held) tip.hidden = true;
      if (!hits.length) this.hover = { key: '', hits: [] };
      return;
    }
    const on = grabbed(hits)!;
    const curve = state.curves[on.joint];
    const constrained = curve && (curve.constrained.position.includes(on.frame) || curve.constrained.rotation.includes(on.frame));
    const keyed = curve?.keyframes.includes(on.frame);
    const tag = keyed ? ' <span class="c">keyframe (drag: IK)</span>' : constrained ? ' <span class="c">constrained</span>' : '';
    let html = `<b>${on.joint}</b> · frame <b data-testid="tooltip-frame">${on.frame}</b>${tag}`;
    if (hits.length > 1) {
      const list = hits.map((h) => `<span class="${h === on ? 'on' : ''}">${h.joint === on.joint ? '' : h.joint + ' '}${h.frame}</span>`).join('');
      html += `<div class="frames">${list}</div><div class="hint">${hits.length} overlap: click again or Tab to cycle</div>`;
    }
    tip.innerHTML = html;
    tip.style.left = `${x}px`;
    tip.style.top = `${y}px`;
    tip.hidden = false;
  }

  /** Tab, or a click on the highlighted sphere: make the next overlapping sphere current. */
  cycle(): boolean {
    const hits = this.hover.hits;
    if (hits.length < 2) return false;
    const on = grabbed(hits)!;
    const next = hits[(hits.indexOf(on) + 1) % hits.length];
    select(next.joint);
    setFrame(next.frame);
    if (this.pointer) this.show(hits, this.pointer.x, this.pointer.y);
    return true;
  }

  /** A plane through a point, facing the camera: what a dragged sphere or joint moves on. */
  dragPlane(point: Vector3): Plane {
    const normal = new Vector3();
    this.view.camera.getWorldDirection(normal);
    return new Plane().setFromNormalAndCoplanarPoint(normal, point);
  }

  /** Where the ray through (x, y) meets the plane (null if it does not). */
  rayPoint(x: number, y: number, plane: Plane): Vector3 | null {
    const { w, h } = this.size();
    const ray = new Raycaster();
    ray.setFromCamera(new Vector2((x / w) * 2 - 1, -(y / h) * 2 + 1), this.view.camera);
    return ray.ray.intersectPlane(plane, new Vector3());
  }
}
