/**
 * Drag feedback latency, measured in the page (a test hook, README "Browser tests"): for each live
 * edit of a drag, when the drag made it, when it went out on the WebSocket, when the reply that
 * names its seq arrived, and when the viewport had drawn that reply's motion (performance.now() ms).
 * An edit that a newer one of the same drag replaced in the page (api.ts Live) is never sent; one
 * that a newer one overtook in the server's queue gets no reply of its own.
 */
export interface LiveTiming {
  seq: number;
  made: number;
  sent?: number;
  received?: number;
  drawn?: number;
}

/** The latest drags' edits only: a long session must not grow this without end. */
const KEPT = 1000;
const timings = new Map<number, LiveTiming>();
/** Replies received whose motion is not drawn yet. */
const undrawn: LiveTiming[] = [];

export function editQueued(seq: number): void {
  timings.set(seq, { seq, made: performance.now() });
  if (timings.size > KEPT) timings.delete(timings.keys().next().value!);
}

export function editSent(seq: number): void {
  const t = timings.get(seq);
  if (t) t.sent = performance.now();
}

export function replyReceived(seq: number | null): void {
  const t = seq === null ? undefined : timings.get(seq);
  if (!t || t.received !== undefined) return;
  t.received = performance.now();
  undrawn.push(t);
}

/** The viewport drew the motion: every reply received until now is on screen. */
export function motionDrawn(): void {
  const now = performance.now();
  for (const t of undrawn.splice(0)) t.drawn = now;
}

export function liveTimings(): LiveTiming[] {
  return [...timings.values()].map((t) => ({ ...t }));
}
