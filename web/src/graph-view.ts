/**
 * One axis of the graph editor's view: the span of frames or values it shows. It follows what it
 * shows (fitted on every draw) until the user zooms or pans it; framing (F) makes it follow again
 * (`follows = true`).
 */
export class Span {
  lo = 0;
  hi = 1;
  /** Fitted to the data on every draw; false once the user has zoomed or panned. */
  follows = true;

  constructor(private readonly minSize: number) {}

  get size(): number {
    return this.hi - this.lo;
  }

  /** Fit [lo, hi] if the span follows the data (and is not `held`, as during a drag). */
  fit(lo: number, hi: number, held = false): void {
    if (!this.follows || held) return;
    this.lo = lo;
    this.hi = hi;
  }

  /** Scale the span by `factor` keeping the value `at` where it is on screen. */
  zoom(at: number, factor: number): void {
    const size = Math.max(this.minSize, this.size * factor);
    const t = this.size > 0 ? (at - this.lo) / this.size : 0.5;
    this.lo = at - t * size;
    this.hi = this.lo + size;
    this.follows = false;
  }

  pan(delta: number): void {
    this.lo += delta;
    this.hi += delta;
    this.follows = false;
  }
}

/** The wheel's turn as a zoom factor: a notch (100) is about 1.16, down (positive) zooms out. */
export function wheelFactor(delta: number): number {
  return Math.exp(Math.max(-500, Math.min(500, delta)) * 0.0015);
}

/** Bounds of some values with a margin, so flat curves still get a readable span. */
export function padded(values: Iterable<number>, minPad: number): [number, number] {
  let lo = Infinity;
  let hi = -Infinity;
  for (const v of values) {
    lo = Math.min(lo, v);
    hi = Math.max(hi, v);
  }
  if (lo > hi) return [-minPad, minPad];
  const pad = Math.max((hi - lo) * 0.15, minPad);
  return [lo - pad, hi + pad];
}
