/**
 * Inline SVG pictures of the calibration poses: the phone on a table, drawn in the viewer's colours
 * (blue screen, orange top edge), standing ones from the front, lying ones from above at a slant.
 * Static markup only (no user text goes in).
 */

import type { PoseName } from "./pose";

const SCREEN = "#1e88e5";
const BODY = "#37474f";
const TOP_EDGE = "#ff9800";
const BACK = "#78909c";
const TABLE = "#8d6e63";

/** The phone seen from the front, upright, centred on (0, 0): 56 × 104. */
function front(): string {
  return `
    <rect x="-28" y="-52" width="56" height="104" rx="8" fill="${BODY}" />
    <rect x="-23" y="-42" width="46" height="82" rx="3" fill="${SCREEN}" />
    <rect x="-28" y="-52" width="56" height="7" rx="3" fill="${TOP_EDGE}" />
    <circle cx="0" cy="-46" r="1.8" fill="#263238" />
    <text x="0" y="6" font-size="11" text-anchor="middle" fill="#e3f2fd" font-family="sans-serif">screen</text>`;
}

/** The phone seen from behind, upright, centred on (0, 0). */
function back(): string {
  return `
    <rect x="-28" y="-52" width="56" height="104" rx="8" fill="${BACK}" />
    <rect x="-28" y="-52" width="56" height="7" rx="3" fill="${TOP_EDGE}" />
    <rect x="8" y="-40" width="14" height="22" rx="4" fill="#263238" />
    <text x="0" y="16" font-size="11" text-anchor="middle" fill="#eceff1" font-family="sans-serif">back</text>`;
}

function table(y: number): string {
  return `<rect x="10" y="${y}" width="220" height="10" rx="3" fill="${TABLE}" />`;
}

function arrowUp(x: number, y: number): string {
  return `<g stroke="#eceff1" stroke-width="3" fill="none" stroke-linecap="round">
      <path d="M ${x} ${y} v -34" /><path d="M ${x - 8} ${y - 26} l 8 -8 l 8 8" /></g>
    <text x="${x + 8}" y="${y - 14}" font-size="12" fill="#eceff1" font-family="sans-serif">up</text>`;
}

/** Standing on an edge: the front view turned by `degrees` (clockwise on screen). */
function standing(degrees: number): string {
  // Upright the phone is 104 tall; turned by 90° it is 56 tall. It rests on the table at y = 150.
  const half = Math.abs(degrees) % 180 === 90 ? 28 : 52;
  return `${table(150)}
    <g transform="translate(120 ${150 - half}) rotate(${degrees})">${front()}</g>`;
}

/** Lying flat: the front (or back) view squashed as if seen from above at a slant. */
function lying(face: "up" | "down"): string {
  return `${table(128)}
    <g transform="translate(112 100) scale(1.5 0.62) rotate(-62)">${face === "up" ? front() : back()}</g>
    ${arrowUp(212, 80)}`;
}

const DRAWINGS: Record<PoseName, () => string> = {
  face_up: () => lying("up"),
  face_up_again: () => lying("up"),
  face_down: () => lying("down"),
  bottom_edge: () => standing(0),
  top_edge: () => standing(180),
  // On its left edge the left edge is down: turned a quarter counter-clockwise, top edge left.
  left_edge: () => standing(-90),
  right_edge: () => standing(90),
};

/** An SVG element's markup for a pose, 240 × 170, with an accessible title. */
export function posePicture(pose: PoseName, title: string): string {
  return `<svg viewBox="0 0 240 170" role="img" aria-label="${title}" data-pose="${pose}"
    xmlns="http://www.w3.org/2000/svg"><title>${title}</title>${DRAWINGS[pose]()}</svg>`;
}
