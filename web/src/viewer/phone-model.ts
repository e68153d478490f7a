/**
 * A recognisable phone built from three.js primitives, in its own device frame:
 * x to the right of the screen, y to its top, z out of the screen (metres × MODEL_SCALE).
 *
 * - body: dark rounded-looking box;
 * - screen: bright blue face on +z with an arrow pointing to the top edge;
 * - top edge (+y): an orange strip along the edge, and a dark notch on the screen;
 * - back (−z): a camera bump near the top;
 * - a small triad: x red, y green, z blue, poking out of the right edge, the top and the screen.
 *
 * The pivot: the root's origin is the point a pose's p is of (pose.point). For
 * "bottom_edge_middle" (a lever-arm fit) the body is shifted up by half its height, so the model
 * turns about the middle of its bottom edge; without a fit (the accelerometer's own path, or an
 * older server) the body stays centred on p, as the sensor's position in it is unknown.
 */

import {
  AxesHelper,
  Box3,
  BoxGeometry,
  CanvasTexture,
  CylinderGeometry,
  Group,
  Mesh,
  MeshStandardMaterial,
  PlaneGeometry,
  SRGBColorSpace,
  Vector3 as ThreeVector3,
} from "three";
import type { Object3D } from "three";
import type { TrackedPoint, Vector3 } from "../protocol";

// A typical phone, m; the model is drawn MODEL_SCALE times larger so that it stays visible
// next to paths of a metre or more.
const PHONE_WIDTH = 0.07; // m, along device x
const PHONE_HEIGHT = 0.14; // m, along device y
const PHONE_THICKNESS = 0.008; // m, along device z
export const MODEL_SCALE = 2;

const SCREEN_MARGIN = 0.004; // m, bezel
const TOP_STRIP_DEPTH = 0.006; // m, how far the orange strip reaches down from the top edge

export interface PhoneModel {
  root: Group;
  /** The body's parts, origin at the body's centre, real size × MODEL_SCALE; a child of root. */
  body: Group;
  /** The body's box (the phone's shell), a child of body. */
  shell: Mesh;
  /** The point the root's origin (pose.p) is of; the body is placed about it. */
  setTrackedPoint(point: TrackedPoint | undefined): void;
  dispose(): void;
}

/**
 * Where the body's centre sits in the root (device frame, scene units = m × MODEL_SCALE) so that
 * the root's origin is `point`: the bottom edge's middle is (0, −height/2, 0) from the centre.
 */
export function bodyOffset(point: TrackedPoint | undefined): Vector3 {
  return point === "bottom_edge_middle" ? [0, (MODEL_SCALE * PHONE_HEIGHT) / 2, 0] : [0, 0, 0];
}

/** Place the body group (its origin the body's centre) inside the model's root for `point`. */
export function placeBody(body: Object3D, point: TrackedPoint | undefined): void {
  const [x, y, z] = bodyOffset(point);
  body.position.set(x, y, z);
}

/** The bottom edge's middle in the body group's own frame (m, device frame, before scaling). */
export const BOTTOM_EDGE_MIDDLE: Readonly<Vector3> = [0, -PHONE_HEIGHT / 2, 0];

const scratchBox = new Box3();
const scratchSize = new ThreeVector3();
const scratchScale = new ThreeVector3();
const scratchCentre = new ThreeVector3();

/**
 * Read back from the drawn meshes, scene units (start-frame m, the model MODEL_SCALE times
 * larger): the centre of the phone's body in the scene, and the body's size along device x
 * (width), y (height) and z (thickness). Writes into `centre` and `size`. What tests compare the
 * pose with: the root's origin (pose.p) and these say where the body was drawn about it.
 */
export function drawnBody(model: PhoneModel, centre: Vector3, size: Vector3): void {
  const geometry = model.shell.geometry;
  if (geometry.boundingBox === null) geometry.computeBoundingBox();
  scratchBox.copy(geometry.boundingBox ?? scratchBox.makeEmpty());
  scratchBox.getSize(scratchSize).multiply(model.shell.getWorldScale(scratchScale));
  scratchBox.getCenter(scratchCentre);
  model.shell.localToWorld(scratchCentre); // updates the parents' world matrices first
  centre[0] = scratchCentre.x;
  centre[1] = scratchCentre.y;
  centre[2] = scratchCentre.z;
  size[0] = scratchSize.x;
  size[1] = scratchSize.y;
  size[2] = scratchSize.z;
}

/** A canvas with the screen's picture: gradient, an arrow to the top edge, "TOP". */
function screenTexture(): CanvasTexture {
  const canvas = document.createElement("canvas");
  canvas.width = 256;
  canvas.height = 512;
  const context = canvas.getContext("2d");
  if (context) {
    const gradient = context.createLinearGradient(0, 0, 0, canvas.height);
    gradient.addColorStop(0, "#4fc3f7");
    gradient.addColorStop(1, "#0277bd");
    context.fillStyle = gradient;
    context.fillRect(0, 0, canvas.width, canvas.height);
    // Canvas row 0 is the screen's top edge (+y): the texture is flipped so v = 1 is up.
    context.fillStyle = "#ffffff";
    context.beginPath();
    context.moveTo(128, 60); // arrow tip, toward +y
    context.lineTo(208, 170);
    context.lineTo(158, 170);
    context.lineTo(158, 300);
    context.lineTo(98, 300);
    context.lineTo(98, 170);
    context.lineTo(48, 170);
    context.closePath();
    context.fill();
    context.font = "bold 56px sans-serif";
    context.textAlign = "center";
    context.fillText("TOP", 128, 390);
  }
  const texture = new CanvasTexture(canvas);
  texture.colorSpace = SRGBColorSpace;
  return texture;
}

/** body: the colour of the phone's back and sides (several phones: one colour each). */
export function createPhoneModel(body: number = 0x263238): PhoneModel {
  const root = new Group();
  root.name = "phone";
  const parts = new Group(); // real size inside, scaled once here
  parts.scale.setScalar(MODEL_SCALE);
  root.add(parts);

  const bodyGeometry = new BoxGeometry(PHONE_WIDTH, PHONE_HEIGHT, PHONE_THICKNESS);
  const bodyMaterial = new MeshStandardMaterial({ color: body, roughness: 0.5, metalness: 0.3 });
  const shell = new Mesh(bodyGeometry, bodyMaterial);
  shell.name = "shell";
  parts.add(shell);

  // Screen: a plane just above the +z face (PlaneGeometry faces +z, v = 1 toward +y).
  const texture = screenTexture();
  const screenGeometry = new PlaneGeometry(
    PHONE_WIDTH - 2 * SCREEN_MARGIN,
    PHONE_HEIGHT - 2 * SCREEN_MARGIN,
  );
  const screenMaterial = new MeshStandardMaterial({
    map: texture,
    emissive: 0x0288d1,
    emissiveIntensity: 0.35,
    roughness: 0.3,
  });
  const screen = new Mesh(screenGeometry, screenMaterial);
  screen.position.z = PHONE_THICKNESS / 2 + 0.0002;
  parts.add(screen);

  // Top edge (+y): an orange strip wrapping the edge, visible from front, back and above.
  const stripGeometry = new BoxGeometry(
    PHONE_WIDTH * 1.01,
    TOP_STRIP_DEPTH,
    PHONE_THICKNESS * 1.15,
  );
  const stripMaterial = new MeshStandardMaterial({ color: 0xff7043, emissive: 0xbf360c, emissiveIntensity: 0.4 });
  const strip = new Mesh(stripGeometry, stripMaterial);
  strip.position.y = PHONE_HEIGHT / 2 - TOP_STRIP_DEPTH / 2;
  parts.add(strip);

  // A notch (earpiece) on the screen near the top edge.
  const notchGeometry = new BoxGeometry(0.022, 0.004, 0.001);
  const notchMaterial = new MeshStandardMaterial({ color: 0x101010 });
  const notch = new Mesh(notchGeometry, notchMaterial);
  notch.position.set(0, PHONE_HEIGHT / 2 - SCREEN_MARGIN - 0.006, PHONE_THICKNESS / 2 + 0.0006);
  parts.add(notch);

  // Camera bump on the back (−z), near the top.
  const bumpGeometry = new CylinderGeometry(0.008, 0.008, 0.002, 24);
  const bumpMaterial = new MeshStandardMaterial({ color: 0x111111, metalness: 0.6, roughness: 0.3 });
  const bump = new Mesh(bumpGeometry, bumpMaterial);
  bump.rotation.x = Math.PI / 2; // the cylinder's axis (y) along device z
  bump.position.set(PHONE_WIDTH / 2 - 0.016, PHONE_HEIGHT / 2 - 0.02, -PHONE_THICKNESS / 2 - 0.001);
  parts.add(bump);

  // Device axes: x red, y green, z blue, long enough to leave the body.
  const triad = new AxesHelper(PHONE_HEIGHT * 0.7);
  parts.add(triad);

  return {
    root,
    body: parts,
    shell,
    setTrackedPoint(point) {
      placeBody(parts, point);
    },
    dispose() {
      for (const disposable of [
        bodyGeometry,
        bodyMaterial,
        screenGeometry,
        screenMaterial,
        texture,
        stripGeometry,
        stripMaterial,
        notchGeometry,
        notchMaterial,
        bumpGeometry,
        bumpMaterial,
      ]) {
        disposable.dispose();
      }
      triad.dispose();
    },
  };
}
