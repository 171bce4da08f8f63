// Typed signals between panels (after the three.js editor): a panel never calls another
// panel, it changes the state and dispatches; whoever shows that part of the state listens.
export class Signal<T = void> {
  private listeners: ((value: T) => void)[] = [];

  add(listener: (value: T) => void): void {
    this.listeners.push(listener);
  }

  dispatch(value: T): void {
    for (const listener of this.listeners) listener(value);
  }
}

export const signals = {
  /** A new session (new shot, project opened): everything is rebuilt. */
  sessionOpened: new Signal(),
  /** Keyframes, constraints, shot length, takes or undo/redo availability changed. */
  projectChanged: new Signal(),
  /** A regenerated motion (and the curves that came with it) arrived. */
  motionChanged: new Signal(),
  frameChanged: new Signal<number>(),
  selectionChanged: new Signal(),
  curveJointsChanged: new Signal(),
  /** A local, not yet answered pose or curve point is being shown during a drag. */
  previewChanged: new Signal(),
  playingChanged: new Signal(),
  /** Once per display frame, before the viewport draws (requestAnimationFrame's time, ms): the
   * playback clock sets the frame here, so the frame it sets is the one drawn. */
  animationFrame: new Signal<number>(),
  status: new Signal<{ text: string; error?: boolean }>(),
  /** Aim the camera at the selected joint (the pose if none), the pose shown, or the whole shot. */
  frameRequested: new Signal<'selection' | 'pose' | 'shot'>(),
  followChanged: new Signal(),
  /** The project's name or its saved state changed (saved, opened, recovered). */
  savedChanged: new Signal(),
};
