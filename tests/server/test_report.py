"""The report (Tables 6.2.1–6.2.3, figs. 6.2.1–6.2.4): equal to bench's numbers on the same
trials, the truth of semicircle / distance trials, the trial selection and the exports."""

from __future__ import annotations

import csv
import io
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from fastapi.testclient import TestClient

from phonepose import bench
from phonepose.app import create_app
from phonepose.archive import Archive
from phonepose.canonical_csv import write_csv
from phonepose.core import simulate as sim
from phonepose.core.samples import Recording, Samples
from phonepose.report import true_endpoint
from phonepose.settings import Settings

SEEDS = (3, 4, 5)
TRACKERS = ("seed", "smoother")


@pytest.fixture
def client(tmp_path: Path) -> TestClient:
    settings = Settings.model_validate(
        {"recordings": tmp_path / "recordings", "web_dist": tmp_path / "no-web", "https": False}
    )
    return TestClient(create_app(settings))


def _import(client: TestClient, recording: Recording, name: str) -> str:
    response = client.post(
        f"/api/trials/import?name={name}", content=write_csv(recording).encode("utf-8")
    )
    assert response.status_code == 201, response.text
    trial_id: str = response.json()["trial_id"]
    return trial_id


def _semicircle(seed: int) -> Recording:
    return sim.simulate("semicircle", seed=seed, phone=sim.draw_phone(seed))


def test_report_equals_bench_on_the_same_trials(client: TestClient) -> None:
    ids = [_import(client, _semicircle(seed), f"semicircle seed {seed}") for seed in SEEDS]
    _import(client, sim.simulate("line_1m", seed=9), "line 9")  # has truth, filtered out by q
    response = client.get(f"/api/report?q=semicircle&trackers={','.join(TRACKERS)}")
    assert response.status_code == 200, response.text
    report = response.json()
    assert report["trial_ids"] == ids  # oldest first
    by_tracker = {s["tracker"]: s for s in report["trackers"]}
    assert list(by_tracker) == list(TRACKERS)

    # bench's own path on the same simulated trials: run_seed, no calibration.
    cases = [
        case
        for seed in SEEDS
        for case in bench.run_seed(seed, ("semicircle",), [(name, "none") for name in TRACKERS])
    ]
    for name in TRACKERS:
        mine = by_tracker[name]
        bench_cases = [c for c in cases if c.tracker == name]  # seed order == trial order
        assert len(mine["trials"]) == len(bench_cases) == len(SEEDS)
        for row, case in zip(mine["trials"], bench_cases, strict=True):
            assert case.per_axis_percent is not None
            assert row["a1_percent"] == case.per_axis_percent[0]
            assert row["a2_percent"] == case.per_axis_percent[1]
            assert row["endpoint_error_m"] == case.endpoint_error_m
            assert row["length_error_m"] == case.length_error_m
        per_axis = [c.per_axis_percent for c in bench_cases if c.per_axis_percent is not None]
        assert mine["means"]["a1_percent"] == bench._mean([p[0] for p in per_axis])
        assert mine["means"]["average_percent"] == bench._mean(
            [0.5 * (p[0] + p[1]) for p in per_axis]
        )
        summary = bench.summarise(bench_cases)
        assert mine["means"]["endpoint_error_median_cm"] == summary["endpoint_median_cm"]
        assert mine["means"]["endpoint_error_p90_cm"] == summary["endpoint_p90_cm"]
        assert set(mine["figures"]) == {"fig-6.2.1", "fig-6.2.2", "fig-6.2.3", "fig-6.2.4"}
        assert all(svg.startswith("<svg") for svg in mine["figures"].values())


def test_true_endpoint_of_declared_truths() -> None:
    samples = Samples.create(np.array([0.0, 1.0]), np.zeros((2, 3)))
    semicircle = Recording(
        samples=samples, metadata={"truth": {"kind": "semicircle", "radius_m": 0.5}}
    )
    found = true_endpoint(semicircle, np.array([0.1, -0.8, 0.0]))
    assert found is not None
    assert found[1].tolist() == [0.0, -1.0, 0.0]  # the chord 2r, on the side the tracker ended
    found = true_endpoint(semicircle, np.array([0.1, 0.3, 0.0]))
    assert found is not None and found[1].tolist() == [0.0, 1.0, 0.0]
    distance = Recording(
        samples=samples, metadata={"truth": {"kind": "distance", "distance_m": 1.0}}
    )
    found = true_endpoint(distance, np.array([0.3, 0.4, 0.1]))
    assert found is not None
    assert np.allclose(found[1], [0.6, 0.8, 0.0])  # 1 m along the tracked horizontal direction
    assert true_endpoint(Recording(samples=samples), np.zeros(3)) is None


def _live_like_trial(archive: Archive, recording: Recording, **meta: Any) -> str:
    """A trial stored as the live path stores one (batches of sample dicts), with its meta."""
    writer = archive.create(kind="trial", **meta)
    s = recording.samples
    rows = [
        {"t": float(s.t[k]), "a": s.accelerometer[k].tolist(), "w": s.gyroscope[k].tolist()}
        for k in range(len(s))
    ]
    for seq, start in enumerate(range(0, len(rows), 60)):
        writer.append(seq, rows[start : start + 60], received_ms=0)
    writer.close()
    return writer.trial_id


def test_semicircle_truth_trials_and_the_selection(client: TestClient, tmp_path: Path) -> None:
    archive = Archive(tmp_path / "recordings")
    recording = _semicircle(7)
    with_truth = _live_like_trial(
        archive, recording, name="arc", truth={"kind": "semicircle", "radius_m": 0.5}
    )
    _live_like_trial(archive, recording, name="arc without truth", truth=None)
    report = client.get("/api/report?q=arc&trackers=seed").json()
    assert report["trial_ids"] == [with_truth]
    row = report["trackers"][0]["trials"][0]
    assert row["truth_kind"] == "semicircle"
    end = np.array(row["model_endpoint_m"])
    true = np.array(row["true_endpoint_m"])
    assert abs(true[1]) == 1.0 and true[0] == 0.0 and np.sign(true[1]) == np.sign(end[1])
    expected = bench.per_axis_percent_error(true, end)
    assert expected is not None
    assert (row["a1_percent"], row["a2_percent"]) == expected
    assert math.isclose(row["endpoint_error_m"], float(np.linalg.norm(end - true)))


def test_report_exports_and_errors(client: TestClient) -> None:
    ids = [_import(client, _semicircle(seed), f"semicircle {seed}") for seed in SEEDS[:2]]
    report = client.get("/api/report?q=semicircle&trackers=seed").json()
    response = client.get("/api/report.csv?q=semicircle&trackers=seed")
    assert response.status_code == 200 and response.headers["content-type"].startswith("text/csv")
    rows = list(csv.DictReader(io.StringIO(response.text)))
    assert [r["trial_id"] for r in rows] == [*ids, ""]
    for row, expected in zip(rows, report["trackers"][0]["trials"], strict=False):
        assert float(row["a1_percent"]) == expected["a1_percent"]
        assert float(row["model_y_m"]) == expected["model_endpoint_m"][1]
    assert rows[-1]["trial"] == "mean"
    assert float(rows[-1]["average_percent"]) == report["trackers"][0]["means"]["average_percent"]
    page = client.get("/api/report.html?q=semicircle&trackers=seed")
    assert page.status_code == 200 and "Table 6.2.3" in page.text and page.text.count("<svg") == 4
    unknown = client.get("/api/report?trackers=nope")
    assert unknown.status_code == 422 and "nope" in unknown.json()["detail"]
    assert client.get("/api/report?ids=20990101-000000-abcdef").status_code == 404


def test_pair_qr_svg(client: TestClient) -> None:
    first = client.get("/api/pair/qr.svg?data=https://192.168.1.5:8443/phone/?pair=ABC234")
    second = client.get("/api/pair/qr.svg?data=https://192.168.1.5:8443/phone/?pair=XYZ789")
    assert first.status_code == 200 and first.headers["content-type"] == "image/svg+xml"
    assert first.text.lstrip().startswith("<svg") and first.text != second.text
    assert client.get("/api/pair/qr.svg").status_code == 422


def test_report_needs_the_access_key_when_one_is_set(tmp_path: Path) -> None:
    key = "report-test-key-0123456789"
    settings = Settings.model_validate(
        {
            "recordings": tmp_path / "recordings",
            "web_dist": tmp_path / "no-web",
            "https": False,
            "access_key": key,
        }
    )
    client = TestClient(create_app(settings))
    for path in ("/api/report", "/api/report.csv", "/api/report.html"):
        assert client.get(f"{path}?trackers=seed").status_code == 403
        assert client.get(f"{path}?trackers=seed&key={key}").status_code == 200
    assert client.get("/api/pair/qr.svg?data=x").status_code == 200  # no trial data in it


def test_truth_trajectory_in_the_start_frame(client: TestClient, tmp_path: Path) -> None:
    recording = _semicircle(8)
    trial_id = _import(client, recording, "truth route")
    response = client.get(f"/api/trials/{trial_id}/truth")
    assert response.status_code == 200, response.text
    found = response.json()
    expected = bench.truth_in_start_frame(recording.truth)
    assert len(found["p"]) == len(expected)  # under the limit: every point
    assert found["p"][0] == [float(v) for v in expected[0]]
    assert found["p"][-1] == [float(v) for v in expected[-1]]
    assert found["t"][0] == 0.0
    assert abs(abs(found["p"][-1][1]) - 1.0) < 0.05  # the 1 m chord across the initial x axis
    samples = Samples.create(np.linspace(0.0, 1.0, 5), np.zeros((5, 3)), np.zeros((5, 3)))
    archive_id = _live_like_trial(
        Archive(tmp_path / "recordings"), Recording(samples=samples), name="no truth"
    )
    assert client.get(f"/api/trials/{archive_id}/truth").status_code == 404
    assert client.get("/api/trials/not-an-id/truth").status_code == 404
