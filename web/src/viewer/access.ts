/**
 * What the laptop pages show the server to see trial data: the access key (from `?key=` in the
 * address the server printed, then kept in localStorage so the other pages have it) or this
 * viewer's token (from `viewer_welcome`, which sees the trials of its paired phones). With no
 * key configured the server is open and neither is needed.
 */

export const TOKEN_KEY = "phonepose.viewer_token";
export const ACCESS_KEY = "phonepose.access_key";
const KEY_HEADER = "X-Phonepose-Key";
const TOKEN_HEADER = "X-Phonepose-Token";

function read(name: string): string | null {
  try {
    return localStorage.getItem(name);
  } catch {
    return null; // storage blocked (private mode): nothing kept
  }
}

function write(name: string, value: string): void {
  try {
    localStorage.setItem(name, value);
  } catch {
    // not kept: the next visit starts over
  }
}

/** The access key: ?key= of this page (kept), else the one kept earlier. */
export function accessKey(search: string = location.search): string | null {
  const fromAddress = new URLSearchParams(search).get("key");
  if (fromAddress) {
    write(ACCESS_KEY, fromAddress);
    return fromAddress;
  }
  return read(ACCESS_KEY);
}

export function viewerToken(): string | null {
  return read(TOKEN_KEY);
}

export function keepViewerToken(token: string): void {
  write(TOKEN_KEY, token);
}

/** Headers for a REST request: the key if there is one, else the viewer token. */
export function accessHeaders(): Record<string, string> {
  const key = accessKey();
  if (key) return { [KEY_HEADER]: key };
  const token = viewerToken();
  return token ? { [TOKEN_HEADER]: token } : {};
}

/** The same as query parameters, for links the browser follows itself (downloads). */
export function withAccess(url: string): string {
  const key = accessKey();
  const token = key ? null : viewerToken();
  if (!key && !token) return url;
  const separator = url.includes("?") ? "&" : "?";
  return key ? `${url}${separator}key=${encodeURIComponent(key)}` : `${url}${separator}token=${encodeURIComponent(token ?? "")}`;
}
