/**
 * Time plots with uPlot: device acceleration, world acceleration, angular rate, velocity and the
 * rest flag, one small chart each, sharing one x axis (s). Fed in the column layout of
 * {@link SeriesBuffer.window}: [x, ax, ay, az, awx, awy, awz, wx, wy, wz, vx, vy, vz, rest].
 * Used live (the last N seconds) and on the trial page (the whole trial).
 */

import uPlot from "uplot";
import "uplot/dist/uPlot.min.css";

interface Group {
  id: string;
  title: string;
  unit: string;
  /** Columns (1-based, after x) drawn in this chart. */
  columns: number[];
  labels: string[];
  step?: boolean;
}

const AXIS_COLOURS = ["#ff5252", "#69f0ae", "#448aff"];
export const PLOT_GROUPS: Group[] = [
  { id: "accel", title: "Acceleration, device frame (with gravity)", unit: "m/s²", columns: [1, 2, 3], labels: ["x", "y", "z"] },
  { id: "world", title: "Acceleration, start frame (gravity removed)", unit: "m/s²", columns: [4, 5, 6], labels: ["x", "y", "z"] },
  { id: "gyro", title: "Angular rate, device frame", unit: "rad/s", columns: [7, 8, 9], labels: ["x", "y", "z"] },
  { id: "velocity", title: "Velocity, start frame", unit: "m/s", columns: [10, 11, 12], labels: ["x", "y", "z"] },
  { id: "rest", title: "Rest (zero velocity)", unit: "", columns: [13], labels: ["rest"], step: true },
];

const PLOT_HEIGHT = 90; // px of plotting area
const FLAT_PAD = 0.1; // ± this around a constant series (uPlot would show 0–100 for all zeros)

/** y range: uPlot's own padding, or ± FLAT_PAD around a series that does not change. */
function padded(_plot: uPlot, min: number | null, max: number | null): uPlot.Range.MinMax {
  if (min === null || max === null) return [-FLAT_PAD, FLAT_PAD];
  if (max - min < 1e-9) return [min - FLAT_PAD, max + FLAT_PAD];
  return uPlot.rangeNum(min, max, 0.1, true);
}

export class TimePlots {
  private readonly charts: { group: Group; chart: uPlot; points: number }[] = [];

  constructor(
    private readonly host: HTMLElement,
    xLabel: string,
    width: number,
  ) {
    for (const group of PLOT_GROUPS) {
      const box = document.createElement("div");
      box.className = "plot";
      box.dataset["testid"] = `plot-${group.id}`;
      host.append(box);
      const series: uPlot.Series[] = [
        { label: xLabel },
        ...group.columns.map((_, k) => ({
          label: group.labels[k] ?? "",
          stroke: group.step ? "#ffca28" : (AXIS_COLOURS[k] ?? "#ccc"),
          width: 1.25,
          points: { show: false },
          ...(group.step ? { fill: "rgba(255, 202, 40, 0.25)", paths: uPlot.paths.stepped?.({ align: 1 }) } : {}),
        })),
      ];
      const options: uPlot.Options = {
        title: group.unit ? `${group.title}, ${group.unit}` : group.title,
        width,
        height: PLOT_HEIGHT + 60,
        series,
        scales: { x: { time: false }, y: { range: group.step ? [-0.1, 1.1] : padded } },
        axes: [
          { stroke: "#90a4ae", grid: { stroke: "#263238" } },
          { stroke: "#90a4ae", grid: { stroke: "#263238" }, size: 50 },
        ],
        legend: { show: true, live: false },
        cursor: { show: true, y: false, drag: { x: false, y: false } },
      };
      const empty: uPlot.AlignedData = [[], ...group.columns.map(() => [])];
      this.charts.push({ group, chart: new uPlot(options, empty, box), points: 0 });
    }
    this.resize(width);
  }

  /** Columns as described above (x first). */
  setData(columns: readonly (readonly (number | null)[])[]): void {
    const x = columns[0] ?? [];
    for (const entry of this.charts) {
      const data = [x, ...entry.group.columns.map((column) => columns[column] ?? [])] as unknown as uPlot.AlignedData;
      entry.chart.setData(data);
      entry.points = x.length;
    }
  }

  /** Put every chart's cursor (the vertical line) at x, in the x axis's units. */
  cursorAt(x: number): void {
    for (const entry of this.charts) {
      if (entry.points === 0) continue;
      const left = entry.chart.valToPos(x, "x");
      if (Number.isFinite(left)) entry.chart.setCursor({ left, top: PLOT_HEIGHT / 2 }, false);
    }
  }

  /** Points in the charts now (the same for all). */
  get points(): number {
    return this.charts[0]?.points ?? 0;
  }

  /** Lay the charts out in as many columns of at least `minimum` px as fit in `width` px. */
  resize(width: number, minimum = 340): void {
    const columns = Math.max(1, Math.min(this.charts.length, Math.floor(width / minimum)));
    this.host.style.gridTemplateColumns = `repeat(${columns}, 1fr)`;
    const chartWidth = Math.max(160, Math.floor(width / columns) - 10);
    for (const entry of this.charts) entry.chart.setSize({ width: chartWidth, height: PLOT_HEIGHT + 60 });
  }
}
