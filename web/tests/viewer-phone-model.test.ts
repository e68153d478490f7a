/** The phone model turns about the point its pose is of (pose.point). */
import { BoxGeometry, Group, Mesh, Vector3 as ThreeVector3 } from "three";
import { describe, expect, it } from "vitest";
import type { Quaternion, Vector3 } from "../src/protocol";
import { BOTTOM_EDGE_MIDDLE, MODEL_SCALE, bodyOffset, drawnBody, placeBody } from "../src/viewer/phone-model";
import type { PhoneModel } from "../src/viewer/phone-model";
import { applyPoseToModel } from "../src/viewer/scene-frame";

const TOLERANCE = 1e-9;
const P: Vector3 = [0.4, -0.2, 0.1]; // m, start frame
const HALF_TURN_ABOUT_Z: Quaternion = [0, 0, 0, 1];
const TILTED: Quaternion = [Math.cos(0.3), Math.sin(0.3) * 0.6, 0, Math.sin(0.3) * 0.8];

/** A root and a body built as createPhoneModel builds them (no meshes: no canvas in node). */
function model(point: "bottom_edge_middle" | "accelerometer" | undefined) {
  const root = new Group();
  const body = new Group();
  body.scale.setScalar(MODEL_SCALE);
  root.add(body);
  placeBody(body, point);
  return { root, body };
}

function world(body: Group, local: Readonly<Vector3>): ThreeVector3 {
  return body.localToWorld(new ThreeVector3(local[0], local[1], local[2]));
}

describe("the phone model's pivot", () => {
  it.each([[HALF_TURN_ABOUT_Z], [TILTED]])("a fit: the bottom edge's middle is at p (q %j)", (q) => {
    const { root, body } = model("bottom_edge_middle");
    applyPoseToModel(root, q, P);
    root.updateMatrixWorld(true);
    const edge = world(body, BOTTOM_EDGE_MIDDLE);
    expect(edge.distanceTo(new ThreeVector3(...P))).toBeLessThan(TOLERANCE);
    // and the body's centre is half a (drawn) phone away from it, not at p.
    const centre = world(body, [0, 0, 0]);
    expect(centre.distanceTo(edge)).toBeCloseTo(-MODEL_SCALE * BOTTOM_EDGE_MIDDLE[1], 9);
  });

  it("a half turn about z moves the body's centre to the other side of p", () => {
    const { root, body } = model("bottom_edge_middle");
    applyPoseToModel(root, [1, 0, 0, 0], P);
    root.updateMatrixWorld(true);
    const before = world(body, [0, 0, 0]);
    applyPoseToModel(root, HALF_TURN_ABOUT_Z, P);
    root.updateMatrixWorld(true);
    const after = world(body, [0, 0, 0]);
    expect(before.y - P[1]).toBeCloseTo(-(after.y - P[1]), 9);
    expect(before.y - P[1]).toBeGreaterThan(0.1);
  });

  it.each(["accelerometer", undefined] as const)("no fit (%s): the body is centred on p", (point) => {
    const { root, body } = model(point);
    applyPoseToModel(root, TILTED, P);
    root.updateMatrixWorld(true);
    expect(world(body, [0, 0, 0]).distanceTo(new ThreeVector3(...P))).toBeLessThan(TOLERANCE);
    expect(bodyOffset(point)).toEqual([0, 0, 0]);
  });
});

describe("drawnBody", () => {
  it("reads the drawn shell's centre and scaled size back from the scene", () => {
    const { root, body } = model("bottom_edge_middle");
    const shell = new Mesh(new BoxGeometry(0.07, 0.14, 0.008));
    body.add(shell);
    const phone: PhoneModel = { root, body, shell, setTrackedPoint: () => undefined, dispose: () => undefined };
    applyPoseToModel(root, HALF_TURN_ABOUT_Z, P);
    const centre: Vector3 = [0, 0, 0];
    const size: Vector3 = [0, 0, 0];
    drawnBody(phone, centre, size);
    // The geometry's vertices are float32: 1e-7 relative.
    size.forEach((value, axis) => expect(value).toBeCloseTo(MODEL_SCALE * [0.07, 0.14, 0.008][axis]!, 6));
    // Turned half about z, the body's centre lies half a drawn height along −y from p.
    const expected = [P[0], P[1] - size[1] / 2, P[2]];
    centre.forEach((value, axis) => expect(value).toBeCloseTo(expected[axis]!, 6));
  });
});
