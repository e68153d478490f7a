/**
 * A three.js view of the start frame (z up, metres) with any number of phones, each drawn in its
 * own colour with its path; used by the live viewer and by the trial replay.
 *
 * Path styles: provisional points (as streamed) in a paler tint of the phone's colour, corrected
 * points (after a `correction`) in the full colour, the provisional points a correction replaced
 * as a faint dashed line, and a white dot where each rest (zero-velocity update) began. Points the
 * tracker held or doubted (their pose carried a note) are drawn faded, toward the background,
 * whether provisional or corrected: the position there is not worth a reading.
 * Camera modes: orbit (free), follow (the orbit target follows the chosen phone), top (looking
 * straight down on the chosen phone).
 */

import {
  AxesHelper,
  BufferAttribute,
  BufferGeometry,
  Color,
  DirectionalLight,
  Float32BufferAttribute,
  HemisphereLight,
  Line,
  LineBasicMaterial,
  LineDashedMaterial,
  PerspectiveCamera,
  Points,
  PointsMaterial,
  Scene,
  Vector3 as ThreeVector3,
  WebGLRenderer,
} from "three";
import { OrbitControls } from "three/addons/controls/OrbitControls.js";
import type { Quaternion, TrackedPoint, Vector3 } from "../protocol";
import type { PathTrack } from "./path-track";
import { createPhoneModel, type PhoneModel } from "./phone-model";
import { applyPoseToModel, makeGroundGrid, SCENE_UP, useSceneUp } from "./scene-frame";

export type CameraMode = "orbit" | "follow" | "top";

/** One colour per phone, in the order the viewer sees them. */
export const PALETTE = [0xffca28, 0x4dd0e1, 0xf06292, 0x9ccc65, 0xba68c8, 0xff8a65];
const PROVISIONAL_TINT = 0.45; // provisional points: this far from the phone colour toward grey
const UNCERTAIN_FADE = 0.7; // held or doubted points: this far from the phone colour toward the background
const BACKGROUND_COLOUR = 0x0f1a20;
const GHOST_COLOUR = 0x78909c;
const REST_COLOUR = 0xffffff;
const REST_POINT_SIZE = 9; // px
const PATH_DOT_SIZE = 3; // px
const FOLLOW_RATE = 0.1; // fraction of the way the camera target moves toward the phone per frame
const GRID_SIZE = 4; // m
const GRID_DIVISIONS = 40; // 10 cm squares
const WORLD_AXES_LENGTH = 0.5; // m
const TOP_HEIGHT = 1.6; // m above the target in the top view

export function paletteColour(index: number): number {
  return PALETTE[index % PALETTE.length] ?? 0xffca28;
}

/** A phone in the scene: its model, its path, the replaced path, the rest markers. */
export class PhoneBody {
  readonly model: PhoneModel;
  readonly line: Line;
  readonly ghost: Line;
  readonly rests: Points;
  /** The path's points as dots over the line (WebGL lines are 1 px): the same buffers. */
  readonly dots: Points;
  /** What the model's origin is of, as the last pose said (undefined: not said, the sensor). */
  trackedPoint: TrackedPoint | undefined = undefined;
  private readonly full = new Color();
  private readonly pale = new Color();
  private readonly faded = new Color();
  private colours = new Float32Array(0);
  private drawnTrack: PathTrack | null = null;
  private drawnArray: Float32Array | null = null;
  private drawnCount = 0;
  private drawnRevision = -1;

  constructor(
    private readonly scene: Scene,
    colour: number,
  ) {
    this.full.setHex(colour);
    this.pale.setHex(colour).lerp(new Color(0x607d8b), PROVISIONAL_TINT);
    this.faded.setHex(colour).lerp(new Color(BACKGROUND_COLOUR), UNCERTAIN_FADE);
    this.model = createPhoneModel(new Color(colour).multiplyScalar(0.35).getHex());
    this.line = new Line(new BufferGeometry(), new LineBasicMaterial({ vertexColors: true }));
    this.line.frustumCulled = false; // the bounding sphere is not recomputed as the path grows
    this.ghost = new Line(
      new BufferGeometry(),
      new LineDashedMaterial({ color: GHOST_COLOUR, dashSize: 0.02, gapSize: 0.015, transparent: true, opacity: 0.7 }),
    );
    this.ghost.frustumCulled = false;
    this.rests = new Points(
      new BufferGeometry(),
      new PointsMaterial({ color: REST_COLOUR, size: REST_POINT_SIZE, sizeAttenuation: false }),
    );
    this.rests.frustumCulled = false;
    this.dots = new Points(
      this.line.geometry,
      new PointsMaterial({ size: PATH_DOT_SIZE, vertexColors: true, sizeAttenuation: false }),
    );
    this.dots.frustumCulled = false;
    scene.add(this.model.root, this.line, this.dots, this.ghost, this.rests);
  }

  /** point: what p is of (pose.point); the model turns about that point of its body. */
  setPose(q: Readonly<Quaternion>, p: Readonly<Vector3>, point?: TrackedPoint): void {
    applyPoseToModel(this.model.root, q, p);
    if (point !== this.trackedPoint) {
      this.trackedPoint = point;
      this.model.setTrackedPoint(point);
    }
  }

  set visible(visible: boolean) {
    this.model.root.visible = visible;
  }

  /** Point the lines at the track's arrays; upload only the new points when nothing else changed. */
  updatePath(track: PathTrack | null): void {
    if (track === null) {
      this.line.geometry.setDrawRange(0, 0);
      this.ghost.geometry.setDrawRange(0, 0);
      this.rests.geometry.setDrawRange(0, 0);
      this.drawnTrack = null;
      this.drawnArray = null;
      this.drawnCount = 0;
      return;
    }
    const rebuilt =
      track !== this.drawnTrack || track.positions !== this.drawnArray || track.revision !== this.drawnRevision;
    if (rebuilt) {
      this.line.geometry.dispose();
      const geometry = new BufferGeometry();
      geometry.setAttribute("position", new BufferAttribute(track.positions, 3)); // no copy
      if (this.colours.length < track.positions.length) this.colours = new Float32Array(track.positions.length);
      this.paint(track, 0, track.count);
      geometry.setAttribute("color", new BufferAttribute(this.colours, 3));
      geometry.setDrawRange(0, track.count);
      this.line.geometry = geometry;
      this.dots.geometry = geometry;
      this.rebuildGhost(track);
      this.drawnTrack = track;
      this.drawnArray = track.positions;
      this.drawnRevision = track.revision;
      this.drawnCount = track.count;
      this.rebuildRests(track, true);
      return;
    }
    if (track.count !== this.drawnCount) {
      const from = Math.min(this.drawnCount, track.count);
      this.paint(track, from, track.count);
      const position = this.line.geometry.getAttribute("position") as BufferAttribute;
      const colour = this.line.geometry.getAttribute("color") as BufferAttribute;
      for (const attribute of [position, colour]) {
        attribute.clearUpdateRanges();
        attribute.addUpdateRange(from * 3, (track.count - from) * 3);
        attribute.needsUpdate = true;
      }
      this.drawnCount = track.count;
      this.line.geometry.setDrawRange(0, track.count);
      this.rebuildRests(track, false);
    }
  }

  /** Rest markers drawn now. */
  restMarkers = 0;

  private paint(track: PathTrack, from: number, to: number): void {
    for (let index = from; index < to; index += 1) {
      const colour =
        track.uncertain[index] === 1 ? this.faded : track.corrected[index] === 1 ? this.full : this.pale;
      this.colours[index * 3] = colour.r;
      this.colours[index * 3 + 1] = colour.g;
      this.colours[index * 3 + 2] = colour.b;
    }
  }

  private rebuildGhost(track: PathTrack): void {
    this.ghost.geometry.dispose();
    const replaced = track.replaced;
    const geometry = new BufferGeometry();
    geometry.setAttribute(
      "position",
      new Float32BufferAttribute(replaced.positions.slice(0, replaced.count * 3), 3),
    );
    this.ghost.geometry = geometry;
    if (replaced.count > 1) this.ghost.computeLineDistances();
  }

  /** Rest markers; unchanged while the count of rests stays (a new trial or correction: force). */
  private rebuildRests(track: PathTrack, force: boolean): void {
    const starts = track.restStarts();
    if (!force && starts.length === this.restMarkers) return;
    const positions = new Float32Array(starts.length * 3);
    starts.forEach((index, k) => {
      const [x, y, z] = track.point(index);
      positions[k * 3] = x;
      positions[k * 3 + 1] = y;
      positions[k * 3 + 2] = z + 0.002; // m, just above the line
    });
    this.rests.geometry.dispose();
    const geometry = new BufferGeometry();
    geometry.setAttribute("position", new BufferAttribute(positions, 3));
    this.rests.geometry = geometry;
    this.restMarkers = starts.length;
  }

  dispose(): void {
    this.scene.remove(this.model.root, this.line, this.dots, this.ghost, this.rests);
    this.model.dispose();
    for (const object of [this.line, this.ghost, this.rests]) object.geometry.dispose();
  }
}

export class SceneView {
  readonly renderer: WebGLRenderer;
  readonly scene = new Scene();
  readonly camera = new PerspectiveCamera(45, 1, 0.01, 200);
  readonly controls: OrbitControls;
  mode: CameraMode = "follow";
  private readonly followStep = new ThreeVector3();

  constructor(private readonly host: HTMLElement) {
    // preserveDrawingBuffer: tests read pixels back, and screenshots see the last frame.
    this.renderer = new WebGLRenderer({ antialias: true, preserveDrawingBuffer: true });
    this.renderer.setPixelRatio(Math.min(window.devicePixelRatio, 2));
    host.append(this.renderer.domElement);
    this.scene.background = new Color(BACKGROUND_COLOUR);
    useSceneUp(this.camera); // before lookAt and before OrbitControls reads camera.up
    this.camera.position.set(0.45, -0.6, 0.5); // m: south-east of the origin and above it
    this.camera.lookAt(0, 0, 0);
    this.controls = new OrbitControls(this.camera, this.renderer.domElement);
    this.controls.enableDamping = true;
    this.controls.target.set(0, 0, 0);
    const sky = new HemisphereLight(0xdfefff, 0x303030, 2.0);
    sky.position.copy(SCENE_UP); // the hemisphere's "sky" is along +z
    this.scene.add(sky);
    const sun = new DirectionalLight(0xffffff, 2.0);
    sun.position.set(1, -1.5, 3);
    this.scene.add(sun);
    this.scene.add(makeGroundGrid(GRID_SIZE, GRID_DIVISIONS));
    const axes = new AxesHelper(WORLD_AXES_LENGTH); // start frame: x red, y green, z (up) blue
    axes.position.z = 0.001; // m: 1 mm above the grid lines it would otherwise fight with
    this.scene.add(axes);
    new ResizeObserver(() => this.resize()).observe(host);
    this.resize();
  }

  addPhone(colour: number): PhoneBody {
    return new PhoneBody(this.scene, colour);
  }

  resize(): void {
    const width = Math.max(1, this.host.clientWidth);
    const height = Math.max(1, this.host.clientHeight);
    this.renderer.setSize(width, height, false);
    this.camera.aspect = width / height;
    this.camera.updateProjectionMatrix();
  }

  setMode(mode: CameraMode, focus: ThreeVector3 | null = null): void {
    this.mode = mode;
    if (mode === "top") {
      const target = focus ?? this.controls.target;
      this.controls.target.copy(target);
      // Straight down, with start-frame +y up on screen (a hair off the pole for the controls).
      this.camera.position.set(target.x, target.y - 0.001, target.z + TOP_HEIGHT);
    }
  }

  /** Aim the camera so that every point of the box [low, high] (m) is in view. */
  fit(low: Readonly<Vector3>, high: Readonly<Vector3>): void {
    const centre = new ThreeVector3((low[0] + high[0]) / 2, (low[1] + high[1]) / 2, (low[2] + high[2]) / 2);
    const size = Math.max(high[0] - low[0], high[1] - low[1], high[2] - low[2], 0.2); // m
    const distance = (size / 2 / Math.tan((this.camera.fov * Math.PI) / 360)) * 1.6 + 0.3;
    this.controls.target.copy(centre);
    if (this.mode === "top") {
      this.camera.position.set(centre.x, centre.y - 0.001, centre.z + distance);
    } else {
      const direction = new ThreeVector3(0.45, -0.6, 0.5).normalize(); // from the south-east, above
      this.camera.position.copy(centre).addScaledVector(direction, distance);
    }
    this.controls.update();
  }

  /** Draw one frame; `focus` is the chosen phone's position (follow / top modes track it). */
  render(focus: ThreeVector3 | null): void {
    if (focus !== null && this.mode !== "orbit") {
      this.followStep.subVectors(focus, this.controls.target).multiplyScalar(FOLLOW_RATE);
      this.controls.target.add(this.followStep);
      this.camera.position.add(this.followStep);
    }
    this.controls.update();
    this.renderer.render(this.scene, this.camera);
  }
}
