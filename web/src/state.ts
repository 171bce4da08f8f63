import type { CharacterMesh } from './character-mesh';
export type Vec3 = [number, number, number];
/** A quaternion as the server writes it: (w, x, y, z). */
export type WireQuat = [number, number, number, number];

export interface Info {
  joints: string[];
  parents: number[];
  offsets: Vec3[];
  fps: number;
  feet: string[];
  /** Set when the server animates a character (betweener edit --character): its file, and which of its bones are the model's joints. */
  character?: { source: string; unit: number; up: string; mapping: Record<string, string>; gltf?: string | null };
}

/** A character as a new session takes it (the server's request.CharacterFile): its BVH file's text; unit, up axis and mapping found when left out. */
export interface CharacterFile {
  source: string;
  bvh: string;
  unit?: number;
  up?: 'y' | 'z';
  rest?: 'zero' | 'first';
  /** The SHA-256 by which the server keeps the glTF file the character was read from (its mesh). */
  gltf?: string | null;
}

/** The bone that plays model joint `joint` (a model joint name, e.g. Hand_L): itself on the model's skeleton, its mapped bone on a character, or null. */
export function boneFor(info: Info, joint: string): string | null {
  const bone = info.character ? info.character.mapping[joint] : joint;
  return bone !== undefined && info.joints.includes(bone) ? bone : null;
}

export interface Keyframe {
  frame: number;
  root_position: Vec3;
  rotations: Record<string, WireQuat>;
}

export interface Constraint {
  frame: number;
  joint: string;
  position?: Vec3;
  rotation?: WireQuat;
  contact?: boolean;
  /** Area of influence: frames farther than this keep the motion they have without the constraint. */
  radius?: number;
  /** How the area of influence fades out; absent: smooth. */
  falloff?: Falloff;
  /** A rotation that pins only these Euler channels (the server's order); absent: all three. */
  channels?: number[];
  /** What the pinned channels are measured against: the world (default) or the parent joint. */
  space?: RotationSpace;
}

/** The shapes of an area of influence (the server's exact.FALLOFF_SHAPES, in order). */
export const FALLOFFS = ['smooth', 'linear', 'constant'] as const;
export type Falloff = (typeof FALLOFFS)[number];

export type RotationSpace = 'global' | 'local';

export type ConstraintKind = 'position' | 'rotation' | 'contact';

/** A lane of the graph editor: a joint's global or local rotation, or the root's position. */
export type GraphLane = 'global' | 'local' | 'root';

export interface Project {
  format: string;
  frames: number;
  fps: number;
  skeleton: { joints: string[]; parents: number[] };
  keyframes: Keyframe[];
  constraints: Constraint[];
}

export interface SessionState {
  id: string;
  project: Project;
  can_undo: boolean;
  can_redo: boolean;
  takes: Record<string, number>;
  /** Editing mode: the take the shot is, kept by the editing model (null outside it). */
  editing: string | null;
  /** Whether the server has an editing model (SKEL-Betweener*). */
  can_edit: boolean;
}

export interface Motion {
  fps: number;
  joints: string[];
  parents: number[];
  root_positions: Vec3[];
  /** Local rotations [T][J]. */
  rotations: WireQuat[][];
  /** Global positions [T][J]. */
  positions: Vec3[][];
  /** [T][feet], a probability of contact per foot. */
  contacts: number[][];
}

export interface Curve {
  joint: string;
  positions: Vec3[];
  rotations: WireQuat[];
  euler: Vec3[];
  euler_order: string;
  constrained: Record<ConstraintKind, number[]>;
  keyframes: number[];
}

/** What the user is dragging before the server has answered it, shown at once. */
export interface Preview {
  /** A curve sphere held at a position. */
  sphere?: { joint: string; frame: number; position: Vec3 };
  /** A keyframe pose being edited (gizmo or IK). */
  pose?: Keyframe;
  /** A graph-editor point held: the three values of its lane (an Euler triple, a root position) at a frame. */
  graph?: { lane: GraphLane; joint: string; frame: number; values: Vec3 };
}

export interface DragStats {
  kind: string;
  durationMs: number;
  framesDrawn: number;
  motionsReceived: number;
  editsSent: number;
}

export const MAX_CURVES = 4;

export const state = {
  info: null as Info | null,
  session: null as SessionState | null,
  motion: null as Motion | null,
  curves: {} as Record<string, Curve>,
  curveJoints: [] as string[],
  selectedJoint: null as string | null,
  /** The name the shot was opened or last saved under (null: never); Save writes there without asking. */
  projectName: null as string | null,
  /** The project as it was opened or last saved (its JSON text), to tell unsaved changes; null: never saved. */
  savedProject: null as string | null,
  /** The pose copied with Ctrl+C, pasted as a keyframe with Ctrl+V. */
  clipboard: null as Keyframe | null,
  /** The camera keeps the root in view as the frame changes (playback, scrubbing). */
  follow: false,
  frame: 0,
  playing: false,
  loop: true,
  gizmoMode: 'rotate' as 'rotate' | 'translate',
  /** The graph editor's rotation channels (global or local), and the root position lane asked for. */
  graph: { space: 'global' as 'global' | 'local', rootPosition: false },
  preview: {} as Preview,
  /** A glTF character's own skinned mesh, drawn and exported while its skeleton is the one animated ("Character…"). */
  characterMesh: null as CharacterMesh | null,
  stats: {
    framesDrawn: 0,
    motionsReceived: 0,
    editsSent: 0,
    dropped: 0,
    /** Edits sent and not yet covered by a reply. */
    pending: 0,
    /** The viewport's current resolution scale (below 1 while software rendering lags). */
    resolutionScale: 1,
    lastDrag: null as DragStats | null,
  },
};

export function frames(): number {
  return state.session?.project.frames ?? 0;
}

export function keyframeAt(frame: number): Keyframe | undefined {
  return state.session?.project.keyframes.find((k) => k.frame === frame);
}

export function jointIndex(name: string): number {
  return state.info ? state.info.joints.indexOf(name) : -1;
}

/** The glTF character's mesh when its skeleton is the one animated (null otherwise). */
export function shownMesh(): CharacterMesh | null {
  const mesh = state.characterMesh;
  return mesh && state.info && mesh.joints.length === state.info.joints.length && mesh.joints.every((j, i) => j === state.info!.joints[i]) ? mesh : null;
}
