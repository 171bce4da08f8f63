import { api } from './api';
import { forwardKinematics, keyframeLocals } from './kinematics';
import { signals } from './signals';
import { boneFor, state, type Info, type Keyframe, type Vec3 } from './state';

/** What the take preview shows: the take, its frame, and the root's and a hand's world positions. */
export interface TakePreview {
  take: string;
  frame: number;
  root: Vec3;
  hand: Vec3;
  handJoint: string;
}

let shown: TakePreview | null = null;

/** The pose the take preview draws (null before one arrived); a read-only test hook. */
export function takePreview(): TakePreview | null {
  return shown ? { ...shown, root: [...shown.root] as Vec3, hand: [...shown.hand] as Vec3 } : null;
}

const handOf = (info: Info) => boneFor(info, 'Hand_L') ?? info.joints[info.joints.length - 1];

/** The skeleton from the side (+X to the left: forward, Z, to the right, Y up), centred on the root, 2 m tall. */
function draw(canvas: HTMLCanvasElement, info: Info, pose: Keyframe | null): Vec3[] {
  const g = canvas.getContext('2d')!;
  g.clearRect(0, 0, canvas.width, canvas.height);
  g.strokeStyle = '#555';
  g.beginPath();
  g.moveTo(0, canvas.height - 6);
  g.lineTo(canvas.width, canvas.height - 6);
  g.stroke();
  if (!pose) return [];
  const positions = forwardKinematics(info, pose.root_position, keyframeLocals(info, pose)).positions;
  const scale = (canvas.height - 12) / 2;
  const cz = pose.root_position[2];
  const at = (p: { y: number; z: number }) => [canvas.width / 2 + (p.z - cz) * scale, canvas.height - 6 - p.y * scale] as const;
  g.strokeStyle = '#7fd4ff';
  g.lineWidth = 2;
  g.beginPath();
  for (let j = 0; j < info.joints.length; j++) {
    const p = info.parents[j];
    if (p < 0) continue;
    g.moveTo(...at(positions[p]));
    g.lineTo(...at(positions[j]));
  }
  g.stroke();
  g.fillStyle = '#ffd166';
  const [hx, hy] = at(positions[info.joints.indexOf(handOf(info))]);
  g.fillRect(hx - 2, hy - 2, 4, 4);
  return positions.map((v) => [v.x, v.y, v.z] as Vec3);
}

/**
 * The take browser (Keyframe panel): the session's takes, a slider over the chosen take's frames
 * (kept in step with the frame box that "Pose from take" reads) and a side view of that frame's
 * pose, read from the server. Replies are latest-wins: one that a newer request overtook is dropped.
 */
export function initTakeBrowser(): void {
  const takes = document.getElementById('take-list') as HTMLSelectElement;
  const box = document.getElementById('take-frame') as HTMLInputElement;
  const slider = document.querySelector('[data-testid=take-slider]') as HTMLInputElement;
  const canvas = document.querySelector('[data-testid=take-preview]') as HTMLCanvasElement;
  const label = document.querySelector('[data-testid=take-preview-frame]') as HTMLElement;
  let asked = 0;
  let wanted = '';

  const show = async () => {
    const id = state.session?.id;
    const take = takes.value;
    const length = state.session?.takes[take] ?? 0;
    slider.max = String(Math.max(0, length - 1));
    slider.disabled = !length;
    const frame = Math.min(Math.max(0, Math.round(Number(slider.value) || 0)), Math.max(0, length - 1));
    const key = `${id}/${take}/${frame}`;
    if (key === wanted) return;
    wanted = key;
    const seq = ++asked;
    if (!id || !take || !state.info) {
      shown = null;
      label.textContent = 'no take';
      draw(canvas, state.info ?? { joints: [], parents: [], offsets: [], fps: 30, feet: [] }, null);
      return;
    }
    try {
      const pose = await api.takeFrame(id, take, frame);
      if (seq !== asked || !state.info) return; // a newer frame was asked for meanwhile
      const positions = draw(canvas, state.info, { frame, ...pose });
      const handJoint = handOf(state.info);
      shown = { take, frame, root: positions[0], hand: positions[state.info.joints.indexOf(handJoint)], handJoint };
      label.textContent = `${take} frame ${frame} / ${length - 1}`;
    } catch (e) {
      if (seq !== asked) return;
      wanted = '';
      label.textContent = `could not read ${take} frame ${frame}: ${(e as Error).message}`;
    }
  };

  slider.addEventListener('input', () => {
    box.value = slider.value;
    void show();
  });
  box.addEventListener('input', () => {
    slider.max = String(Math.max(0, (state.session?.takes[takes.value] ?? 1) - 1)); // before the value, which it bounds
    slider.value = box.value;
    void show();
  });
  takes.addEventListener('change', () => void show());
  for (const s of [signals.sessionOpened, signals.projectChanged]) s.add(() => void show());
}
