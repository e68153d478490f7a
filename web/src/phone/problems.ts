/**
 * Why no motion data comes, in plain words for the person holding the phone.
 */

export type Problem =
  | "insecure_context" // the page is not https:// or localhost: browsers deliver no motion events
  | "unsupported" // the browser has no DeviceMotionEvent at all
  | "permission_denied" // the user (or a site setting) refused motion access
  | "no_sensor" // events come, but without accelerationIncludingGravity (all null)
  | "no_events" // nothing came at all, for no reason we can see
  | "protocol_version"; // the server speaks another protocol version

export interface ProblemFacts {
  secureContext: boolean;
  hasDeviceMotionEvent: boolean;
  permission: "granted" | "denied" | "default" | "unknown";
  /** devicemotion events with accelerationIncludingGravity. */
  usefulEvents: number;
  /** devicemotion events without it (all fields null when there is no sensor). */
  emptyEvents: number;
}

/** The most likely reason for missing motion data; null when data flows. */
export function diagnose(facts: ProblemFacts): Problem | null {
  if (facts.usefulEvents > 0) return null;
  if (!facts.secureContext) return "insecure_context";
  if (!facts.hasDeviceMotionEvent) return "unsupported";
  if (facts.permission === "denied") return "permission_denied";
  if (facts.emptyEvents > 0) return "no_sensor";
  return "no_events";
}

export function describeProblem(problem: Problem, where: Location = location): string {
  const port = where.port || (where.protocol === "https:" ? "443" : "80");
  switch (problem) {
    case "insecure_context":
      return (
        `This page is not a secure context (${where.protocol}//${where.host}), so the browser ` +
        `sends it no motion data. Open the https:// address the phonepose server printed and ` +
        `accept (trust) its certificate; or, on Android with a USB cable, run ` +
        `"adb reverse tcp:${port} tcp:${port}" on the computer and open ` +
        `http://localhost:${port}/phone/ on the phone.`
      );
    case "unsupported":
      return "This browser does not offer motion sensors (no DeviceMotionEvent). Try Chrome or Safari on the phone.";
    case "permission_denied":
      return (
        "Motion access was refused. Allow \"Motion & orientation\" for this site in the browser's " +
        "site settings (on iOS: reload the page and tap Allow), then press Start again."
      );
    case "no_sensor":
      return (
        "Motion events arrive but carry no values: this device has no motion sensor, or motion " +
        "access is blocked in the browser's site settings."
      );
    case "no_events":
      return (
        "No motion events have arrived yet. This device may have no motion sensor, or the " +
        "browser is holding them back; keep the page open and in front, and try moving the phone."
      );
    case "protocol_version":
      return "The server speaks another protocol version. Reload this page to get the matching one.";
  }
}
