/**
 * How a page words what the tracker says of its positions: a tape-measure reading, or the
 * sentence saying why there is none (`measurement.unresolved`), and the pose notes ("position
 * held: no rest for 14 s"). Pure functions, shared by the phone page, the viewer and the trial page.
 *
 * Units: distances arrive in m; `unit` chooses what the page prints.
 */

export type DistanceUnit = "m" | "cm";

/** The keys of a measurement (or a stored run's segment) that its reading is made of. */
export interface ReadingSource {
  /** m, straight line, rest to rest */
  distance_m: number;
  /** m, 1σ; null or absent without one */
  distance_sigma_m?: number | null;
  /** Why there is no reading (the tracker held the position): shown instead of a number. */
  unresolved?: string | undefined;
}

/** A measurement as text: `value` and `sigma` are empty when it is unresolved, `unresolved` then holds the sentence. */
export interface ReadingText {
  value: string;
  sigma: string;
  unresolved: string | null;
}

const DIGITS: Record<DistanceUnit, number> = { m: 3, cm: 1 };
const SCALE: Record<DistanceUnit, number> = { m: 1, cm: 100 };

function amount(metres: number, unit: DistanceUnit): string {
  return (metres * SCALE[unit]).toFixed(DIGITS[unit]);
}

/** "0.512 m" and "± 0.010 m", or no number and the sentence when the move is unresolved. */
export function readingText(source: ReadingSource, unit: DistanceUnit = "m"): ReadingText {
  if (source.unresolved !== undefined && source.unresolved !== "") {
    return { value: "", sigma: "", unresolved: sentence(source.unresolved) };
  }
  const sigma = source.distance_sigma_m;
  return {
    value: `${amount(source.distance_m, unit)} ${unit}`,
    sigma: sigma === null || sigma === undefined ? "" : `± ${amount(sigma, unit)} ${unit}`,
    unresolved: null,
  };
}

/** One line of a list of readings: "0.512 ± 0.010 m", or "no reading: <why>". */
export function readingLine(source: ReadingSource, unit: DistanceUnit = "m"): string {
  const text = readingText(source, unit);
  if (text.unresolved !== null) return `No reading: ${lowerFirst(text.unresolved)}`;
  const sigma = source.distance_sigma_m;
  return sigma === null || sigma === undefined
    ? text.value
    : `${amount(source.distance_m, unit)} ± ${amount(sigma, unit)} ${unit}`;
}

/** A note or reason from the server as a sentence: capital first letter, a full stop at the end. */
export function sentence(text: string): string {
  const trimmed = text.trim();
  if (trimmed === "") return "";
  const first = trimmed.charAt(0).toUpperCase() + trimmed.slice(1);
  return /[.!?]$/.test(first) ? first : `${first}.`;
}

function lowerFirst(text: string): string {
  return text.charAt(0).toLowerCase() + text.slice(1);
}
