import { ApiError } from './api';

// What the user reads when something is refused: a sentence saying what could not be done and,
// where the server's `field: reason` message names a field, which one, in the editor's words.
// The request itself (method and path) is for the console, never for the status bar.

/** The server's field names as the editor's panels call them. */
const FIELDS: Record<string, string> = {
  frames: 'shot length',
  frame: 'frame',
  joint: 'joint',
  name: 'name',
  project: 'project',
  take: 'take',
  take_frame: "take's frame",
  body: 'file',
  position: 'position',
  rotation: 'rotation',
  contact: 'contact',
  radius: 'area of influence',
  falloff: 'falloff',
  root_position: 'root position',
  session: 'session',
  message: 'edit',
};

/** `constraints[3].frame` -> "frame of constraint 3"; `rotations.Hand_L` -> "rotation of Hand_L". */
function fieldName(path: string): string {
  const parts = path.split('.');
  const last = parts[parts.length - 1].replace(/\[\d+\]$/, '');
  const joint = parts.length > 1 && parts[parts.length - 2] === 'rotations' ? parts[parts.length - 1] : null;
  const name = joint ? `rotation of ${joint}` : FIELDS[last] ?? last.replace(/_/g, ' ');
  const item = /^(constraints|keyframes)\[(\d+)\]/.exec(path);
  return item && item[0] !== path ? `${name} of ${item[1].slice(0, -1)} ${item[2]}` : name;
}

/** One `field: reason` line (after a prefix such as "invalid project: ") as "check the <field>
 * (<reason>)"; a line naming no field as it is. */
function explainLine(line: string): string {
  const m = /^(.*?: )??([A-Za-z_][\w.[\]]*): (.+)$/.exec(line.trim());
  return m ? `${m[1] ?? ''}check the ${fieldName(m[2])} (${m[3]})` : line.trim();
}

/** The server's detail (lines joined by '; ') as one clause: the first line, and how many more. */
function explainDetail(detail: string): string {
  const lines = detail.split('; ').filter((l) => l.trim());
  if (!lines.length) return 'the server gave no reason';
  const more = lines.length > 1 ? ` and ${lines.length - 1} more` : '';
  return explainLine(lines[0]) + more;
}

/** "Could not <action>: <why>", for any error a REST call, the live channel or the page raised. */
export function plainError(action: string, e: unknown): string {
  if (e instanceof ApiError) {
    if (e.status === 404 && e.detail.startsWith('session')) {
      return `Could not ${action}: this shot's session is gone from the server (it was closed or the server restarted); open the project again or start a new shot.`;
    }
    return `Could not ${action}: ${explainDetail(e.detail)}.`;
  }
  // fetch rejects with a TypeError when the server cannot be reached at all
  if (e instanceof TypeError) return `Could not ${action}: the Betweener server does not answer (is it still running?).`;
  return `Could not ${action}: ${explainDetail(e instanceof Error ? e.message : String(e))}.`;
}
