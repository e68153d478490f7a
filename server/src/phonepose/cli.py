"""The ``phonepose`` command line.

``serve`` runs the live server; the other commands print exactly one JSON object (or, for
``trackers``, one name per line) on stdout and log to stderr.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import logging
import os
import signal
import sys
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

from phonepose import archive_cli, protocol
from phonepose.core import trackers
from phonepose.core.calibration import GRAVITY, MIN_STATIC_DURATION_S
from phonepose.settings import Settings, SettingsError, load_settings

log = logging.getLogger("phonepose")

EXIT_BAD_INPUT = 2
REPOSITORY = Path(__file__).resolve().parents[3]


def _print_json(data: dict[str, Any]) -> None:
    sys.stdout.write(json.dumps(data, indent=2, allow_nan=False) + "\n")


# -- serve ---------------------------------------------------------------------------------


def _add_serve(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    parser = sub.add_parser(
        "serve", help="run the live server (HTTP for the laptop, HTTPS for phones)"
    )
    for name, field in Settings.model_fields.items():
        flag = "--" + name.replace("_", "-")
        if field.annotation is bool:
            parser.add_argument(
                flag,
                dest=name,
                action=argparse.BooleanOptionalAction,
                default=None,
                help=field.description,
            )
        else:
            parser.add_argument(flag, dest=name, default=None, help=field.description)


def _urls(settings: Settings, lan: list[str]) -> tuple[str, str | None]:
    http_host = settings.http_host if settings.http_host not in ("0.0.0.0", "") else "127.0.0.1"
    laptop = f"http://{http_host}:{settings.http_port}/"
    if not settings.https:
        return laptop, None
    host = settings.public_host or (lan[0] if lan else "127.0.0.1")
    return laptop, f"https://{host}:{settings.https_port}/phone/"


class _Server:
    """A uvicorn server that leaves signal handling to :func:`serve`, which runs two."""

    @staticmethod
    def make(config: Any) -> Any:
        import uvicorn

        class Quiet(uvicorn.Server):
            @contextlib.contextmanager
            def capture_signals(self) -> Iterator[None]:
                yield

        return Quiet(config)


def serve(settings: Settings) -> int:
    import uvicorn

    from phonepose.app import create_app
    from phonepose.netinfo import lan_addresses, terminal_qr
    from phonepose.runtime import run as run_on_fast_loop
    from phonepose.runtime import settle_gc
    from phonepose.security import exposure_warning, prepare_access, redact_secrets
    from phonepose.tls import ensure_certificate

    settings, key_configured = prepare_access(settings)
    lan = lan_addresses()
    certificate = None
    if settings.https:
        hosts = sorted(
            {
                "127.0.0.1",
                "localhost",
                *lan,
                *([settings.public_host] if settings.public_host else []),
            }
        )
        certificate = ensure_certificate(settings.state_dir, hosts)
    app = create_app(settings, ca_certificate=certificate.ca if certificate else None)
    servers = [
        _Server.make(
            uvicorn.Config(
                app,
                host=settings.http_host,
                port=settings.http_port,
                log_level=settings.log_level,
                ws="websockets-sansio",
                ws_max_size=settings.max_message_bytes,
                ws_per_message_deflate=False,  # small JSON on a LAN: zlib costs more than it saves
            )
        )
    ]
    if certificate is not None:
        servers.append(
            _Server.make(
                uvicorn.Config(
                    app,
                    host=settings.https_host,
                    port=settings.https_port,
                    log_level=settings.log_level,
                    ws="websockets-sansio",
                    ws_max_size=settings.max_message_bytes,
                    ws_per_message_deflate=False,  # zlib costs more CPU than it saves
                    lifespan="off",
                    ssl_certfile=str(certificate.certificate),
                    ssl_keyfile=str(certificate.key),
                )
            )
        )

    redact_secrets()  # the access log shows paths without ?key= / ?token= values
    laptop, phone = _urls(settings, lan)
    lines = [
        "",
        "phonepose is running.",
        f"  Laptop viewer:  {laptop}"
        + (
            f"?key={settings.access_key}  (the key shows every phone)"
            if settings.access_key
            else ""
        ),
        f"  Phone on this machine: {laptop}phone/",
    ]
    if phone:
        lines += [
            f"  Phone on the same Wi-Fi: {phone}",
            f"  (certificate authority for phones: {phone.replace('/phone/', '')}"
            "/phonepose-ca.pem)",
            "",
            terminal_qr(phone),
        ]
    else:
        lines += ["  HTTPS is off: phones on the LAN get no motion events over plain HTTP."]
    if settings.https and settings.https_host not in ("127.0.0.1", "localhost", "::1"):
        lines += ["  Anyone on this network can open the phone page and stream to this server."]
    warning = exposure_warning(settings, key_configured)
    if warning:
        lines += ["", warning]
    sys.stderr.write("\n".join(lines) + "\n\n")
    sys.stderr.flush()

    async def main() -> None:
        loop = asyncio.get_running_loop()

        def stop() -> None:
            for server in servers:
                server.should_exit = True

        for sig in (signal.SIGINT, signal.SIGTERM):
            loop.add_signal_handler(sig, stop)
        settle_gc()  # the app is built: keep the collector out of the live path
        await asyncio.gather(*(server.serve() for server in servers))

    run_on_fast_loop(main())
    return 0


# -- small commands ------------------------------------------------------------------------


def _trackers() -> int:
    for name in trackers.names():
        sys.stdout.write(f"{name}\t{trackers.description(name)}\n")
    return 0


def _schema(args: argparse.Namespace) -> int:
    schema = protocol.json_schema()
    text = json.dumps(schema, indent=2, sort_keys=True) + "\n"
    if args.write:
        target = REPOSITORY / "shared" / "protocol" / "schema.json"
        target.write_text(text, encoding="utf-8")
        log.info("wrote %s", target)
    sys.stdout.write(text)
    return 0


def frame_vectors() -> dict[str, Any]:
    """Browser-convention test vectors that the Python and TypeScript conversions must match."""
    import numpy as np

    from phonepose.core import frames

    rng = np.random.default_rng(2026)
    angles = [
        (0.0, 0.0, 0.0),
        (90.0, 0.0, 0.0),
        (0.0, 90.0, 0.0),
        (0.0, 0.0, 45.0),
        (0.0, -90.0, 0.0),
        (180.0, 45.0, -30.0),
        (359.9, -179.9, 89.9),
        (30.0, 60.0, -60.0),
    ]
    angles += [
        (float(a), float(b), float(g))
        for a, b, g in zip(
            rng.uniform(0, 360, 24).round(1),
            rng.uniform(-180, 180, 24).round(1),
            rng.uniform(-90, 90, 24).round(1),
            strict=True,
        )
    ]
    orientation = []
    for alpha, beta, gamma in angles:
        q = frames.orientation_from_w3c_angles(
            np.asarray(alpha), np.asarray(beta), np.asarray(gamma)
        )
        orientation.append(
            {"alpha": alpha, "beta": beta, "gamma": gamma, "q": [round(float(v), 15) for v in q]}
        )
    rates = [
        (0.0, 0.0, 0.0),
        (90.0, 0.0, 0.0),
        (0.0, -45.5, 0.0),
        (0.0, 0.0, 180.0),
        (12.3, -4.5, 67.8),
    ]
    rotation_rate = [
        {
            "deg_s": list(r),
            "rad_s": [round(float(v), 15) for v in frames.angular_rate_from_w3c(np.asarray(r))],
        }
        for r in rates
    ]
    return {
        "about": "deviceorientation alpha/beta/gamma (deg, intrinsic Z-X'-Y'') -> quaternion "
        "[w,x,y,z] device->earth, w >= 0; rotationRate alpha/beta/gamma (deg/s, about "
        "x/y/z) -> [x,y,z] rad/s. Made by `phonepose vectors --write`.",
        "orientation": orientation,
        "rotation_rate": rotation_rate,
    }


def _vectors(args: argparse.Namespace) -> int:
    text = json.dumps(frame_vectors(), indent=1) + "\n"
    if args.write:
        target = REPOSITORY / "shared" / "vectors" / "frames.json"
        target.write_text(text, encoding="utf-8")
        log.info("wrote %s", target)
    sys.stdout.write(text)
    return 0


class BadInput(Exception):
    """A file or argument the user can fix: exit code 2 and one line on stderr."""


def _read_recording(path: str) -> Any:
    from phonepose.canonical_csv import CsvFormatError, read_csv

    try:
        data = Path(path).read_bytes()
    except OSError as error:
        raise BadInput(f"{path}: {error.strerror}") from None
    try:
        return read_csv(data)
    except CsvFormatError as error:
        raise BadInput(f"{path}: {error}") from None


def _read_calibration(path: str | None) -> Any:
    if path is None:
        return None
    from phonepose.core.calibration import AccelerometerCalibration

    try:
        data = json.loads(Path(path).read_text(encoding="utf-8"))
        return AccelerometerCalibration.from_json(data)
    except OSError as error:
        raise BadInput(f"{path}: {error.strerror}") from None
    except (ValueError, KeyError, TypeError) as error:
        raise BadInput(
            f"{path}: not a calibration written by `phonepose calibrate` ({error})"
        ) from None


def _replay(args: argparse.Namespace) -> int:
    from phonepose.replay import replay

    if args.tracker is not None and args.tracker not in trackers.names():
        raise BadInput(f"unknown tracker {args.tracker!r}; known: {', '.join(trackers.names())}")
    recording = _read_recording(args.input)
    calibration = _read_calibration(args.calibration)
    try:
        result = replay(recording, args.tracker, calibration=calibration)
    except ValueError as error:
        raise BadInput(f"{args.input}: {error}") from None
    if args.trajectory:
        Path(args.trajectory).write_text(result.trajectory_csv(), encoding="utf-8")
    summary = result.summary()
    summary["calibration"] = None if calibration is None else calibration.method
    _print_json(summary)
    return 0


def _calibrate(args: argparse.Namespace) -> int:
    from phonepose.core.calibration import CalibrationError, calibrate

    recording = _read_recording(args.input)
    samples = recording.samples
    try:
        result = calibrate(
            samples.t,
            samples.accelerometer,
            samples.gyroscope if samples.has_gyroscope else None,
            method=args.method,
            gravity=args.gravity,
            min_duration_s=args.min_pose,
        )
    except CalibrationError as error:
        raise BadInput(f"{args.input}: {error}") from None
    _print_json(result.to_json())
    return 0


def _simulate(args: argparse.Namespace) -> int:
    from phonepose.canonical_csv import write_csv
    from phonepose.core import simulate

    if args.trajectory in simulate.CALIBRATION_METHODS:
        recording = simulate.simulate_calibration(
            args.trajectory, seed=args.seed, rate_hz=args.rate, ideal=args.ideal
        )
    elif args.trajectory in simulate.TRAJECTORIES:
        recording = simulate.simulate(
            args.trajectory,
            seed=args.seed,
            rate_hz=args.rate,
            ideal=args.ideal,
            hand=not args.table,
        )
    else:
        known = ", ".join((*simulate.TRAJECTORIES, *simulate.CALIBRATION_METHODS))
        raise BadInput(f"unknown trajectory {args.trajectory!r}; known: {known}")
    out = Path(args.output or f"{args.trajectory}-{args.seed}.csv")
    out.write_text(write_csv(recording), encoding="utf-8")
    sidecar = out.with_suffix(".json")
    sidecar.write_text(json.dumps(recording.metadata, indent=2) + "\n", encoding="utf-8")
    _print_json(
        {
            "csv": str(out),
            "metadata": str(sidecar),
            "samples": len(recording.samples),
            "trajectory": args.trajectory,
            "seed": args.seed,
            "moves": recording.metadata.get("moves", []),
        }
    )
    return 0


def _convert(args: argparse.Namespace) -> int:
    from phonepose.canonical_csv import CsvFormatError, write_csv
    from phonepose.importers import ImportRefused, Input, read_export

    items = []
    for path in args.input:
        try:
            items.append(Input(Path(path).read_bytes(), Path(path).name))
        except OSError as error:
            raise BadInput(f"{path}: {error.strerror}") from None
    label = " + ".join(args.input)
    try:
        imported = read_export(items, format=args.format)
        text = write_csv(imported.recording)
    except (ImportRefused, CsvFormatError) as error:
        raise BadInput(f"{label}: {error}") from None
    out = Path(args.output)
    try:
        out.write_text(text, encoding="utf-8")
    except OSError as error:
        raise BadInput(f"{out}: {error.strerror}") from None
    _print_json({**imported.summary(), "name": imported.name, "output": str(out)})
    return 0


def _bench(args: argparse.Namespace) -> int:
    if args.what == "load":
        from phonepose import loadbench

        return loadbench.main(args)
    if args.what == "lever-arm":
        from phonepose import bench_lever_arm

        return bench_lever_arm.main(args)
    if args.what == "speed" and _blas_threads_left():
        # Measured as the server's tracker workers run it (``tracking``): numpy's BLAS on one
        # thread. Its own threads spin between the small products and count as CPU time on
        # the other core, which "per CPU second on one core" must not. The environment is read
        # once, when numpy loads: the command starts again with it set.
        from phonepose.tracking import BLAS_THREAD_VARIABLES

        environment = {**os.environ, **dict.fromkeys(BLAS_THREAD_VARIABLES, "1")}
        os.execve(sys.executable, [sys.executable, *sys.argv], environment)
    from phonepose import bench

    return bench.main(args)


def _blas_threads_left() -> bool:
    from phonepose.tracking import BLAS_THREAD_VARIABLES

    return any(os.environ.get(name) != "1" for name in BLAS_THREAD_VARIABLES)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="phonepose", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)
    _add_serve(sub)
    sub.add_parser("trackers", help="list the trackers, the default first")

    replay = sub.add_parser("replay", help="run a tracker over a canonical CSV recording")
    replay.add_argument("input", help="canonical CSV (t, ax..az, wx..wz, optional os_q*, truth)")
    replay.add_argument("--tracker", default=None, help="tracker name (default: the best)")
    replay.add_argument(
        "--calibration", default=None, help="a JSON printed by `phonepose calibrate`"
    )
    replay.add_argument("--json", action="store_true", help="print JSON (the only output)")
    replay.add_argument(
        "--trajectory",
        default=None,
        help="also write t,px,py,pz,qw,qx,qy,qz for every row to this CSV",
    )

    calibrate = sub.add_parser("calibrate", help="accelerometer calibration from resting poses")
    calibrate.add_argument("input", help="canonical CSV of the phone resting in poses")
    calibrate.add_argument("--method", choices=["auto", "four-pose", "six-face"], default="auto")
    calibrate.add_argument(
        "--min-pose",
        type=float,
        default=MIN_STATIC_DURATION_S,
        help="s, the shortest still pose that counts, as held (default %(default)g)",
    )
    calibrate.add_argument(
        "--gravity",
        type=float,
        default=GRAVITY,
        help="m/s², the local g the poses are fitted to (default %(default)g, standard gravity)",
    )
    calibrate.add_argument("--json", action="store_true", help="print JSON (the only output)")

    simulate = sub.add_parser("simulate", help="write a simulated recording with truth")
    simulate.add_argument(
        "trajectory",
        help="semicircle, line_1m, line_30cm, l_shape, "
        "figure8_tilt, rotation_in_place, four-pose or six-face",
    )
    simulate.add_argument("--seed", type=int, default=0)
    simulate.add_argument("--rate", type=float, default=60.0, help="Hz (default 60)")
    simulate.add_argument("--ideal", action="store_true", help="no sensor or delivery errors")
    simulate.add_argument("--table", action="store_true", help="no hand: rests are still")
    simulate.add_argument("--output", "-o", default=None, help="CSV path (a .json goes beside)")

    convert = sub.add_parser(
        "convert",
        help="turn a phyphox or Sensor Logger export (or a trial ZIP) into a canonical CSV",
    )
    convert.add_argument(
        "input",
        nargs="+",
        help="the export: a zip or CSV; two single-sensor phyphox exports may go together",
    )
    convert.add_argument("--output", "-o", required=True, help="the canonical CSV to write")
    convert.add_argument(
        "--format",
        choices=["auto", "phyphox", "sensor-logger", "phonepose", "canonical"],
        default="auto",
        help="found from the content when auto (the default)",
    )
    convert.add_argument("--json", action="store_true", help="print JSON (the only output)")

    bench = sub.add_parser("bench", help="accuracy and speed benchmarks")
    bench.add_argument("what", choices=["accuracy", "speed", "load", "lever-arm"])
    bench.add_argument("--quick", action="store_true", help="fewer seeds: under a minute")
    bench.add_argument("--seeds", type=int, default=None, help="Monte-Carlo seeds per case")
    bench.add_argument(
        "--first-seed",
        type=int,
        default=1000,
        help="first seed (fresh seeds, not the ones tuned on)",
    )
    bench.add_argument(
        "--datasets",
        default=None,
        help="folder of real recordings (default ../shared/datasets if present)",
    )
    bench.add_argument(
        "--report", default="bench-results", help="folder for the report (markdown and figures)"
    )
    bench.add_argument("--phones", type=int, default=100, help="load: simulated phones")
    bench.add_argument(
        "--seconds", type=float, default=30.0, help="load: s measured (after the phones joined)"
    )
    bench.add_argument("--key", default=None, help="load: the access key viewers give")
    bench.add_argument("--profile", default=None, help="load: cProfile the server into this file")
    bench.add_argument(
        "--lockstep",
        action="store_true",
        help="load: every phone makes the same motion at the same time (the worst case)",
    )
    bench.add_argument(
        "--tracker-workers",
        type=int,
        default=None,
        help="load: the server's tracker worker processes (default: the server's default)",
    )
    bench.add_argument("--json", action="store_true", help="print JSON")
    schema = sub.add_parser("schema", help="print the protocol's JSON Schema")
    schema.add_argument(
        "--write", action="store_true", help="also write shared/protocol/schema.json"
    )
    vectors = sub.add_parser("vectors", help="print the frame-conversion test vectors")
    vectors.add_argument(
        "--write", action="store_true", help="also write shared/vectors/frames.json"
    )
    archive_cli.add_parser(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    logging.basicConfig(
        level=logging.INFO, stream=sys.stderr, format="%(levelname)s %(name)s: %(message)s"
    )
    args = build_parser().parse_args(argv)
    if args.command == "serve":
        overrides = {name: getattr(args, name) for name in Settings.model_fields}
        try:
            settings = load_settings(overrides)
        except SettingsError as error:
            sys.stderr.write(f"phonepose: {error}\n")
            return EXIT_BAD_INPUT
        return serve(settings)
    if args.command == "trackers":
        return _trackers()
    if args.command == "schema":
        return _schema(args)
    if args.command == "vectors":
        return _vectors(args)
    if args.command == "archive":
        return archive_cli.run(args)
    commands = {
        "replay": _replay,
        "calibrate": _calibrate,
        "simulate": _simulate,
        "convert": _convert,
        "bench": _bench,
    }
    try:
        return commands[args.command](args)
    except BadInput as error:
        sys.stderr.write(f"phonepose: {error}\n")
        return EXIT_BAD_INPUT


if __name__ == "__main__":
    raise SystemExit(main())
