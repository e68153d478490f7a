/** readings.ts: a reading, or the sentence instead of it; the tracker's notes as sentences. */
import { describe, expect, it } from "vitest";
import { readingLine, readingText, sentence } from "../src/readings";

const WHY = "the move lasted 35 s without a rest: longer than 30 s, the sensors cannot tell where it went";

describe("readingText", () => {
  it("gives the distance and its 1σ", () => {
    expect(readingText({ distance_m: 0.5123, distance_sigma_m: 0.0104 })).toEqual({
      value: "0.512 m",
      sigma: "± 0.010 m",
      unresolved: null,
    });
    expect(readingText({ distance_m: 0.5123, distance_sigma_m: null }, "cm")).toEqual({
      value: "51.2 cm",
      sigma: "",
      unresolved: null,
    });
  });

  it("gives the sentence and no number when the move is unresolved", () => {
    const text = readingText({ distance_m: 0, distance_sigma_m: 0.5, unresolved: WHY });
    expect(text.value).toBe("");
    expect(text.sigma).toBe("");
    expect(text.unresolved).toBe(
      "The move lasted 35 s without a rest: longer than 30 s, the sensors cannot tell where it went.",
    );
  });
});

describe("readingLine", () => {
  it("puts the ± between the numbers and the unit once", () => {
    expect(readingLine({ distance_m: 1.0021, distance_sigma_m: 0.0123 })).toBe("1.002 ± 0.012 m");
    expect(readingLine({ distance_m: 1.0021, distance_sigma_m: 0.0123 }, "cm")).toBe("100.2 ± 1.2 cm");
    expect(readingLine({ distance_m: 0.3 })).toBe("0.300 m");
  });

  it("says why there is no reading, with no digit of the held distance or its σ", () => {
    const line = readingLine({ distance_m: 0, distance_sigma_m: 0.5, unresolved: WHY }, "cm");
    expect(line).toBe(
      "No reading: the move lasted 35 s without a rest: longer than 30 s, the sensors cannot tell where it went.",
    );
    expect(line).not.toMatch(/±|cm|0\.5|50\.0/);
  });

  it("takes an empty reason for none", () => {
    expect(readingLine({ distance_m: 0.25, unresolved: "" })).toBe("0.250 m");
  });
});

describe("sentence", () => {
  it.each([
    ["position held: no rest for 14 s", "Position held: no rest for 14 s."],
    ["position uncertain: no rest for 9 s", "Position uncertain: no rest for 9 s."],
    [
      "position held: no rest yet (hold the phone still for a moment)",
      "Position held: no rest yet (hold the phone still for a moment).",
    ],
    ["Already a sentence.", "Already a sentence."],
    ["  ", ""],
  ])("%j → %j", (note, expected) => {
    expect(sentence(note)).toBe(expected);
  });
});
