/**
 * The viewer pair code: `?pair=CODE` in the phone URL (the viewer shows it as a QR code), kept in
 * localStorage so a reload or an installed app keeps it. 6 characters, A–Z and 2–9.
 */

export const PAIR_KEY = "phonepose.pair";
export const PAIR_PATTERN = /^[A-Z2-9]{6}$/;

export function normalisePairCode(value: string | null): string | null {
  if (value === null) return null;
  const code = value.trim().toUpperCase();
  return PAIR_PATTERN.test(code) ? code : null;
}

/** The code from the URL (stored then), else the stored one, else null. */
export function loadPairCode(search: string = location.search): string | null {
  const fromUrl = normalisePairCode(new URLSearchParams(search).get("pair"));
  try {
    if (fromUrl) {
      window.localStorage.setItem(PAIR_KEY, fromUrl);
      return fromUrl;
    }
    return normalisePairCode(window.localStorage.getItem(PAIR_KEY));
  } catch {
    return fromUrl;
  }
}
