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

async function send(method: string, path: string, body?: unknown, raw = false): Promise<Response> {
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
  return response;
}

async function call<T>(method: string, path: string, body?: unknown, raw = false): Promise<T> {
  return (await (await send(method, path, body, raw)).json()) as T;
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
  /** A glTF character's file as the server keeps it for projects (CharacterFile.gltf, its SHA-256). */
  characterGltf: async (digest: string) => (await send('GET', `/api/characters/gltf/${encodeURIComponent(digest)}`)).arrayBuffer(),
  /** The node of each joint of a kept glTF character's file (as characterFromGltf answers them). */
  characterGltfNodes: (digest: string) => call<{ nodes: number[] }>('GET', `/api/characters/gltf/${encodeURIComponent(digest)}/nodes`),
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
 * What a drag's edit changes (its op, drag id and slot), as the server's live.py `_drag_key` has
 * it; null for any other edit. Of two edits with the same key, the later one sets everything the
 * earlier one did, so the earlier one need not be applied at all.
 */
function dragKey(e: LiveEdit): string | null {
  if (!('drag' in e) || !e.drag) return null;
  if (e.op === 'set_constraint') {
    const kind = e.position ? 'position' : e.rotation ? 'rotation' : 'contact';
    return JSON.stringify([e.op, e.drag, e.frame, e.joint, kind]);
  }
  return e.op === 'set_keyframe' ? JSON.stringify([e.op, e.drag, e.frame]) : null;
}

interface Outgoing {
  seq: number;
  text: string;
}

/**
 * The session's live channel. An edit goes out the moment it happens, except a drag's edit while
 * an earlier one is still being computed: that one is held in the page, a newer edit of the same
 * drag replaces it, and it goes out when the reply comes. So the server computes the drag's newest
 * position at once instead of first parsing the positions it has already been overtaken by, and
 * an edit's time on the wire is its time being answered. The server also drops stale edits that
 * reach it together and answers the newest, so the newest reply is always the one to show.
 */
export class Live {
  private socket: WebSocket | null = null;
  private seq = 0;
  private queue: string[] = [];
  /** A drag's edit waiting for the reply to the edit before it (see the class comment). */
  private held: (Outgoing & { key: string }) | null = null;
  /** The newest edit given to `send`, held or sent. */
  lastSent = 0;
  /** The newest edit on the wire. */
  private lastTransmitted = 0;
  lastAnswered = 0;

  constructor(
    private readonly sessionId: string,
    private readonly onReply: (reply: LiveReply, final: boolean) => void,
    private readonly onClosed: (reason: string) => void,
    /** Called as each edit goes out on the wire (its `seq`). */
    private readonly onTransmit: (seq: number) => void = () => {},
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
      // the edits on the wire are answered (a reply without a seq answers one that could not be read)
      if (reply.seq === null || reply.seq >= this.lastTransmitted) this.release();
      // an error is worth showing even when a newer motion has overtaken it
      if (!reply.error && reply.seq !== null && reply.seq < this.lastAnswered) return;
      if (reply.seq !== null) this.lastAnswered = Math.max(this.lastAnswered, reply.seq);
      this.onReply(reply, reply.seq === this.lastSent);
    };
    socket.onclose = (event) => {
      if (this.socket === socket) {
        this.socket = null;
        // nothing on the wire will be answered; an edit held goes out on a new connection
        this.lastAnswered = this.lastTransmitted;
        this.onClosed(event.reason || `live connection closed (${event.code})`);
        this.release();
      }
    };
  }

  /** The `seq` that the next `send` gives its edit. */
  get nextSeq(): number {
    return this.seq + 1;
  }

  send(edit: LiveEdit, curves: string[]): number {
    const seq = ++this.seq;
    this.lastSent = seq;
    const out = { seq, text: JSON.stringify({ edit: { seq, ...edit }, curves }) };
    const key = dragKey(edit);
    if (key !== null && this.lastTransmitted > this.lastAnswered) {
      if (this.held?.key !== key) this.release();  // another drag's edit goes out first, in order
      this.held = { ...out, key };  // one of the same drag is replaced: it need not be applied
      return seq;
    }
    this.release();
    this.transmit(out);
    return seq;
  }

  /** The held edit, if any, goes out now. */
  private release(): void {
    const held = this.held;
    this.held = null;
    if (held) this.transmit(held);
  }

  private transmit(out: Outgoing): void {
    this.lastTransmitted = out.seq;
    if (this.socket && this.socket.readyState === WebSocket.OPEN) this.socket.send(out.text);
    else {
      this.queue.push(out.text);
      if (!this.socket) this.open();
    }
    this.onTransmit(out.seq);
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
