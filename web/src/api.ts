import { Quaternion } from 'three';
import type { CharacterFile, Curve, Falloff, Info, Keyframe, Motion, RotationSpace, SessionState, Vec3, WireQuat } from './state';

// The one place where the server's (w, x, y, z) meets three.js's (x, y, z, w).
export function toQuaternion(q: WireQuat, target = new Quaternion()): Quaternion {
  return target.set(q[1], q[2], q[3], q[0]);
}

export function fromQuaternion(q: Quaternion): WireQuat {
  return [q.w, q.x, q.y, q.z];
}

/** A refusal by the server: `detail` is its message (`field: reason` lines joined by '; '). */
export class ApiError extends Error {
  constructor(readonly status: number, readonly detail: string, readonly request: string) {
    super(detail);
  }
}

const TOKEN_KEY = 'betweener.token';
let token: string | null = null;

/**
 * The server's per-launch token, which every API call carries (docs/rig.md, Security): given in the
 * address the server printed (`?token=`), kept for this tab in sessionStorage (a reload still has
 * it) and taken out of the address bar, so that it is not in the history or a copied link.
 */
export function apiToken(): string {
  if (token === null) {
    const url = new URL(location.href);
    const given = url.searchParams.get('token');
    if (given) {
      sessionStorage.setItem(TOKEN_KEY, given);
      url.searchParams.delete('token');
      history.replaceState(history.state, '', url.pathname + url.search + url.hash);
    }
    token = given || sessionStorage.getItem(TOKEN_KEY) || '';
  }
  return token;
}

async function call<T>(method: string, path: string, body?: unknown, raw = false): Promise<T> {
  const init: RequestInit = { method, headers: { Authorization: `Bearer ${apiToken()}` } };
  if (body !== undefined) {
    init.body = raw ? (body as string | ArrayBuffer) : JSON.stringify(body);
    const type = !raw ? 'application/json' : body instanceof ArrayBuffer ? 'application/octet-stream' : 'text/plain';
    (init.headers as Record<string, string>)['Content-Type'] = type;
  }
  const response = await fetch(path, init);
  if (!response.ok) {
    let detail = `${response.status} ${response.statusText}`;
    try {
      const json = await response.json();
      if (json && typeof json.detail === 'string') detail = json.detail;
    } catch {
      // not JSON: the status line says enough
    }
    throw new ApiError(response.status, detail, `${method} ${path}`);
  }
  return (await response.json()) as T;
}

const session = (id: string) => `/api/sessions/${encodeURIComponent(id)}`;

export const api = {
  info: () => call<Info>('GET', '/api/info'),
  /** A new shot, on `character` when given (else on the server's skeleton). */
  newSession: (frames: number, character?: CharacterFile | null) =>
    call<SessionState>('POST', '/api/sessions', character ? { frames, character } : { frames }),
  /** A glTF/GLB character (the file's bytes) as newSession takes it, and the file's node of each of its joints. */
  characterFromGltf: (name: string, glb: ArrayBuffer) =>
    call<{ character: CharacterFile; nodes: number[] }>('POST', `/api/characters/gltf?name=${encodeURIComponent(name)}`, glb, true),
  /** The skeleton a session animates (the server's, or its character's). */
  sessionInfo: (id: string) => call<Info>('GET', `${session(id)}/info`),
  /** The character a session animates, with its file's text (null on the server's skeleton). */
  sessionCharacter: (id: string) => call<{ character: CharacterFile | null }>('GET', `${session(id)}/character`),
  openProject: (project: string) => call<SessionState>('POST', '/api/sessions', { project }),
  getSession: (id: string) => call<SessionState>('GET', session(id)),
  closeSession: (id: string) => call<unknown>('DELETE', session(id)),
  motion: (id: string) => call<Motion>('GET', `${session(id)}/motion`),
  curves: (id: string, joints: string[]) =>
    call<Record<string, Curve>>('GET', `${session(id)}/curves?joints=${joints.map(encodeURIComponent).join(',')}`),
  removeKeyframe: (id: string, frame: number) => call<SessionState>('DELETE', `${session(id)}/keyframes/${frame}`),
  keyframeFromTake: (id: string, frame: number, take: string, takeFrame: number) =>
    call<SessionState>('POST', `${session(id)}/keyframes/${frame}/from-take`, { take, take_frame: takeFrame }),
  takeFrame: (id: string, take: string, frame: number) =>
    call<Omit<Keyframe, 'frame'>>('GET', `${session(id)}/takes/${encodeURIComponent(take)}/frames/${frame}`),
  editTake: (id: string, take: string) => call<SessionState>('POST', `${session(id)}/editing`, { take }),
  stopEditing: (id: string) => call<SessionState>('DELETE', `${session(id)}/editing`),
  undo: (id: string) => call<SessionState>('POST', `${session(id)}/undo`),
  setFrames: (id: string, frames: number) => call<SessionState>('PUT', `${session(id)}/frames`, { frames }),
  importTake: (id: string, name: string, bvh: string) =>
    call<SessionState>('POST', `${session(id)}/takes?name=${encodeURIComponent(name)}`, bvh, true),
  exportBvhUrl: (id: string) => `${session(id)}/export.bvh?token=${encodeURIComponent(apiToken())}`,
  projects: () => call<{ projects: string[] }>('GET', '/api/projects'),
  saveProject: (name: string, id: string) =>
    call<{ saved: string }>('PUT', `/api/projects/${encodeURIComponent(name)}`, { session: id }),
};

export type LiveEdit =
  | { op: 'set_constraint'; frame: number; joint: string; position?: Vec3; rotation?: WireQuat; contact?: boolean; drag?: string; channels?: number[]; space?: RotationSpace }
  | { op: 'remove_constraint'; frame: number; joint: string; kind: 'position' | 'rotation' | 'contact' }
  | { op: 'set_radius'; frame: number; joint: string; kind: 'position' | 'rotation' | 'contact'; radius: number | null }
  | { op: 'set_falloff'; frame: number; joint: string; kind: 'position' | 'rotation' | 'contact'; falloff: Falloff }
  | ({ op: 'set_keyframe'; drag?: string } & Keyframe)
  | { op: 'move_keyframes'; moves: { frame: number; to: number }[] }
  | { op: 'undo' | 'redo' | 'regenerate' };

export interface LiveReply {
  seq: number | null;
  motion?: Motion;
  curves?: Record<string, Curve>;
  dropped?: number;
  can_undo?: boolean;
  can_redo?: boolean;
  error?: string;
}

/**
 * The session's live channel. Edits go out the moment they happen (never waiting for a
 * reply): the server drops the stale ones and answers the newest, so the newest reply is
 * always the one to show.
 */
export class Live {
  private socket: WebSocket | null = null;
  private seq = 0;
  private queue: string[] = [];
  lastSent = 0;
  lastAnswered = 0;

  constructor(
    private readonly sessionId: string,
    private readonly onReply: (reply: LiveReply, final: boolean) => void,
    private readonly onClosed: (reason: string) => void,
  ) {
    this.open();
  }

  private open(): void {
    const scheme = location.protocol === 'https:' ? 'wss' : 'ws';
    const live = `${session(this.sessionId)}/live?token=${encodeURIComponent(apiToken())}`;
    const socket = new WebSocket(`${scheme}://${location.host}${live}`);
    this.socket = socket;
    socket.onopen = () => {
      for (const text of this.queue) socket.send(text);
      this.queue = [];
    };
    socket.onmessage = (event) => {
      const reply = JSON.parse(event.data as string) as LiveReply;
      // an error is worth showing even when a newer motion has overtaken it
      if (!reply.error && reply.seq !== null && reply.seq < this.lastAnswered) return;
      if (reply.seq !== null) this.lastAnswered = Math.max(this.lastAnswered, reply.seq);
      this.onReply(reply, reply.seq === this.lastSent);
    };
    socket.onclose = (event) => {
      if (this.socket === socket) {
        this.socket = null;
        // nothing sent so far will be answered; the next edit opens a new connection
        this.lastAnswered = this.lastSent;
        this.onClosed(event.reason || `live connection closed (${event.code})`);
      }
    };
  }

  send(edit: LiveEdit, curves: string[]): number {
    const seq = ++this.seq;
    this.lastSent = seq;
    const text = JSON.stringify({ edit: { seq, ...edit }, curves });
    if (this.socket && this.socket.readyState === WebSocket.OPEN) this.socket.send(text);
    else {
      this.queue.push(text);
      if (!this.socket) this.open();
    }
    return seq;
  }

  /** Edits sent that no reply has covered yet. */
  get pending(): number {
    return this.lastSent - this.lastAnswered;
  }

  close(): void {
    const socket = this.socket;
    this.socket = null;
    socket?.close();
  }
}
