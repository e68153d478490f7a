/** The stored zip that carries several dropped files in one import request. */
import { describe, expect, it } from "vitest";
import { bundle, crc32 } from "../src/trials/bundle";

const text = (value: string): Uint8Array => new TextEncoder().encode(value);

describe("crc32", () => {
  it("gives the standard check value", () => {
    expect(crc32(text("123456789"))).toBe(0xcbf43926);
  });
});

describe("bundle", () => {
  it("writes each file once, stored, with a directory that points at it", () => {
    const zip = bundle([
      { name: "a/Gyroscope.zip", data: text("gyro") },
      { name: "Gyroscope.zip", data: text("again") },
    ]);
    const view = new DataView(zip.buffer);
    expect(view.getUint32(0, true)).toBe(0x04034b50);
    const end = zip.length - 22;
    expect(view.getUint32(end, true)).toBe(0x06054b50);
    expect(view.getUint16(end + 10, true)).toBe(2);
    const directory = view.getUint32(end + 16, true);
    expect(view.getUint32(directory, true)).toBe(0x02014b50);
    const nameLength = view.getUint16(directory + 28, true);
    const name = new TextDecoder().decode(zip.slice(directory + 46, directory + 46 + nameLength));
    expect(name).toBe("Gyroscope.zip"); // the path cut off
    const second = directory + 46 + nameLength;
    const secondName = zip.slice(second + 46, second + 46 + view.getUint16(second + 28, true));
    expect(new TextDecoder().decode(secondName)).toBe("1-Gyroscope.zip"); // made unique
    expect(view.getUint32(directory + 16, true)).toBe(crc32(text("gyro")));
    expect(new TextDecoder().decode(zip.slice(30 + 13, 30 + 13 + 4))).toBe("gyro");
  });
});
