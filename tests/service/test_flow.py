"""The whole product through real HTTP: upload, job, progress, result, previews, fleet."""

from __future__ import annotations

import json
from typing import Any

import pytest

from soac.calibration import pose_difference
from soac.log.schema import CalibrationResult, SensorPose
from tests.service.conftest import LONG, TINY, Service, start_job, wait_state

pytestmark = pytest.mark.slow


def test_upload_then_read_and_list(service: Service, drive_log: dict[str, Any]) -> None:
    assert drive_log["id"].startswith("log_")
    assert drive_log["vehicle_id"] == "synth-0002"
    assert [s["id"] for s in drive_log["summary"]["sensors"]] == [
        "cam_front",
        "cam_front_left",
        "cam_front_right",
        "lidar_top",
    ]
    with service.client() as c:
        got = c.get(f"/v1/drive-logs/{drive_log['id']}")
        assert got.status_code == 200
        assert got.json() == drive_log
        listed = c.get("/v1/drive-logs", params={"limit": 500}).json()
        assert drive_log["id"] in [item["id"] for item in listed["items"]]


def test_job_runs_to_a_result_with_previews(service: Service, drive_log: dict[str, Any]) -> None:
    with service.client() as c:
        job = start_job(c, drive_log["id"])
        assert job["state"] == "queued"
        done = wait_state(c, job["id"], ("succeeded", "failed"))
        assert done["state"] == "succeeded", done["error"]
        assert done["attempts"] == 1
        assert done["progress"]["phase"] == "done"
        assert done["progress"]["fraction"] == 1.0
        assert done["started_at"] <= done["finished_at"]

        resp = c.get(done["result_url"])
        assert resp.status_code == 200
        result = CalibrationResult.model_validate(resp.json())
        assert result.format == "soac.calibration-result" and result.version == 1
        assert set(result.sensors) == {
            "cam_front",
            "cam_front_left",
            "cam_front_right",
            "lidar_top",
        }
        ref = result.sensors["cam_front"]
        assert ref.translation == [0.0, 0.0, 0.0] and ref.time_offset_s == 0.0
        for s in result.sensors.values():
            assert len(s.matrix) == 4 and s.matrix[3] == [0.0, 0.0, 0.0, 1.0]

        previews = c.get(done["previews_url"]).json()["previews"]
        assert {p["sensor"] for p in previews} == {"cam_front", "cam_front_left", "cam_front_right"}
        png = c.get(previews[0]["url"])
        assert png.status_code == 200
        assert png.headers["content-type"] == "image/png"
        assert png.content.startswith(b"\x89PNG\r\n\x1a\n")
        assert c.get(f"/v1/jobs/{job['id']}/previews/lidar_top.png").status_code == 404

        # Each camera's frames (SOAC_PREVIEW_FRAMES=2 here), a prior and a result panel each.
        for p in previews:
            assert len(p["frames"]) == 2
            assert [f["frame"] for f in p["frames"]] == sorted(f["frame"] for f in p["frames"])
            for f in p["frames"]:
                prior, calibrated = c.get(f["prior_url"]), c.get(f["calibrated_url"])
                assert prior.headers["content-type"] == "image/png"
                assert prior.content.startswith(b"\x89PNG") and prior.content != calibrated.content
        cam = previews[0]["sensor"]
        base = f"/v1/jobs/{job['id']}/previews/{cam}"
        assert c.get(f"{base}/999/prior.png").status_code == 404
        assert c.get(f"{base}/{previews[0]['frames'][0]['frame']}/truth.png").status_code == 422

        # The log has ground truth: the result says how far prior and result are from it.
        gt_error = c.get(done["result_url"]).json()["ground_truth_error"]
        assert set(gt_error) == {"prior", "result"}
        for label in ("prior", "result"):
            assert set(gt_error[label]) == {"cam_front_left", "cam_front_right", "lidar_top"}
        # The priors were perturbed by 5 degrees: the prior's error says so.
        assert all(e["rotation_deg"] > 1.0 for e in gt_error["prior"].values())

        losses = c.get(f"/v1/jobs/{job['id']}/losses").json()
        steps = [pt["step"] for pt in losses["points"]]
        assert steps and steps == sorted(set(steps)) and steps[-1] == TINY["epochs"] * 3
        assert all(pt["losses"] for pt in losses["points"])

        listed = c.get("/v1/jobs", params={"state": "succeeded", "vehicle_id": "synth-0002"})
        assert job["id"] in [j["id"] for j in listed.json()["items"]]
        other = c.get("/v1/jobs", params={"state": "failed"}).json()["items"]
        assert job["id"] not in [j["id"] for j in other]


def test_accepted_result_becomes_the_vehicles_start_and_drift_is_reported(
    service: Service, drive_log: dict[str, Any]
) -> None:
    with service.client() as c:
        # A tolerance nothing can meet makes every sensor's verdict unreliable.
        strict = {**TINY, "ok_tolerance": [1e-9, 1e-9, 1e-9]}
        first = wait_state(
            c, start_job(c, drive_log["id"], config=strict)["id"], ("succeeded", "failed")
        )
        assert first["state"] == "succeeded"
        assert first["prior_source"] in ("log", "vehicle")
        assert first["verdict"] == "unreliable"
        assert first["sensor_verdicts"]["cam_front"] == "ok"
        assert first["sensor_verdicts"]["lidar_top"] == "unreliable"
        before = c.get("/v1/vehicles/synth-0002/calibrations")
        refused = c.post(f"/v1/jobs/{first['id']}:accept")
        assert refused.status_code == 409
        assert "unreliable" in refused.text and "lidar_top" in refused.text
        assert "override" in refused.text
        after = c.get("/v1/vehicles/synth-0002/calibrations")
        assert after.status_code == before.status_code and after.text == before.text
        assert c.get(f"/v1/jobs/{first['id']}").json()["accepted_at"] is None
        bad = c.post(f"/v1/jobs/{first['id']}:accept", json={"override": 5})
        assert bad.status_code == 422 and "override" in bad.text
        accepted = c.post(
            f"/v1/jobs/{first['id']}:accept", json={"override": "overlay checked by hand"}
        )
        assert accepted.status_code == 200, accepted.text
        assert accepted.json()["accepted_at"] is not None

        history = c.get("/v1/vehicles/synth-0002/calibrations").json()
        assert history["current"]["job_id"] == first["id"]
        assert history["current"]["verdict"] == "unreliable"
        assert history["current"]["override"] == "overlay checked by hand"
        assert history["calibrations"][0]["job_id"] == first["id"]
        assert history["calibrations"][0]["current"] is True
        first_result = c.get(first["result_url"]).json()
        current = history["current"]["sensors"]["lidar_top"]
        assert current["translation"] == first_result["sensors"]["lidar_top"]["translation"]

        second = wait_state(c, start_job(c, drive_log["id"])["id"], ("succeeded", "failed"))
        assert second["state"] == "succeeded"
        assert second["prior_source"] == "vehicle"
        result = c.get(second["result_url"]).json()
        drift = result["drift_from_current"]
        assert drift["from_job"] == first["id"]
        assert set(drift["sensors"]) >= {"cam_front_left", "cam_front_right", "lidar_top"}
        for d in drift["sensors"].values():
            assert d["rotation_deg"] >= 0 and d["translation_m"] >= 0
        # The second job started from the first result, so its change from prior is its
        # drift from the vehicle's calibration.
        lidar = result["sensors"]["lidar_top"]["change_from_prior"]
        assert lidar["rotation_deg"] == pytest.approx(
            drift["sensors"]["lidar_top"]["rotation_deg"], abs=1e-3
        )

        accept = c.post(f"/v1/jobs/{second['id']}:accept", json={"override": "test run"})
        assert accept.status_code == 200, accept.text
        history = c.get("/v1/vehicles/synth-0002/calibrations").json()
        # An override is kept only where it was needed.
        needed = second["verdict"] == "unreliable"
        assert history["current"]["override"] == ("test run" if needed else None)
        assert [h["job_id"] for h in history["calibrations"][:2]] == [second["id"], first["id"]]
        assert [h["current"] for h in history["calibrations"][:2]] == [True, False]
        assert {first["id"], second["id"]} <= set(history["jobs"])
        # Each accepted calibration's drift from the vehicle's first one, per sensor.
        oldest = history["calibrations"][-1]
        assert all(d["rotation_deg"] == 0 for d in oldest["drift_from_first"].values())
        for cal in history["calibrations"][:2]:
            for sid, d in cal["drift_from_first"].items():
                rot, trans, dt = pose_difference(
                    SensorPose.model_validate(cal["sensors"][sid]),
                    SensorPose.model_validate(oldest["sensors"][sid]),
                )
                assert d["rotation_deg"] == pytest.approx(rot, abs=1e-9)
                assert d["translation_m"] == pytest.approx(trans, abs=1e-9)
                assert d["time_offset_ms"] == pytest.approx(dt * 1e3, abs=1e-9)


def test_request_priors_win_over_the_vehicle(service: Service, drive_log: dict[str, Any]) -> None:
    pose = {"translation": [0.0, -0.4, 0.3], "rotation": [0.5, 0.5, -0.5, 0.5], "time_offset_s": 0}
    with service.client() as c:
        job = start_job(c, drive_log["id"], priors={"lidar_top": pose})
        done = wait_state(c, job["id"], ("succeeded", "failed"))
        assert done["state"] == "succeeded" and done["prior_source"] == "request"
        bad = c.post(
            "/v1/jobs",
            json={"drive_log_id": drive_log["id"], "priors": {"radar_9": pose}},
        )
        assert bad.status_code == 422
        assert "radar_9" in json.dumps(bad.json())


def test_bad_job_requests_name_the_field(service: Service, drive_log: dict[str, Any]) -> None:
    with service.client() as c:
        cases = [
            ({"drive_log_id": "log_nope"}, "drive_log_id"),
            ({"drive_log_id": drive_log["id"], "config": {"epochs": 0}}, "epochs"),
            ({"drive_log_id": drive_log["id"], "config": {"no_such": 1}}, "no_such"),
            ({"drive_log_id": drive_log["id"], "method": "magic"}, "method"),
            ({"drive_log_id": drive_log["id"], "callback_url": "ftp://x"}, "callback_url"),
            # Sizes a job may not ask for, and the device, which is the worker's to choose.
            ({"drive_log_id": drive_log["id"], "config": {"epochs": 81}}, "config.epochs"),
            ({"drive_log_id": drive_log["id"], "config": {"lidar_rays": 10**7}}, "lidar_rays"),
            (
                {"drive_log_id": drive_log["id"], "config": {"resolutions": [16, 32, 99999]}},
                "config.resolutions",
            ),
            (
                {"drive_log_id": drive_log["id"], "config": {"resolutions": [16] * 11}},
                "config.resolutions",
            ),
            (
                {"drive_log_id": drive_log["id"], "config": {"epochs": 80, "steps_per_epoch": 999}},
                "SOAC_MAX_JOB_STEPS",
            ),
            ({"drive_log_id": drive_log["id"], "config": {"device": "cuda:0"}}, "config.device"),
        ]
        for body, field in cases:
            resp = c.post("/v1/jobs", json=body)
            assert resp.status_code == 422, (body, resp.text)
            assert field in resp.text, (body, resp.text)


def test_pagination(service: Service, drive_log: dict[str, Any]) -> None:
    with service.client() as c:
        full = c.get("/v1/jobs", params={"limit": 500}).json()
        assert full["total"] >= 2
        first = c.get("/v1/jobs", params={"limit": 1}).json()
        assert len(first["items"]) == 1 and first["next_page_token"]
        token = first["next_page_token"]
        second = c.get("/v1/jobs", params={"limit": 1, "page_token": token}).json()
        assert second["items"][0]["id"] == full["items"][1]["id"]
        logs = c.get("/v1/drive-logs", params={"limit": 1}).json()
        assert logs["items"] and (logs["next_page_token"] is None) == (logs["total"] == 1)
        assert [j["created_at"] for j in full["items"]] == sorted(
            (j["created_at"] for j in full["items"]), reverse=True
        )


def test_deleting_a_drive_log(service: Service, log_archive) -> None:
    from tests.service.conftest import upload

    with service.client() as c:
        log = upload(c, log_archive)
        assert c.delete(f"/v1/drive-logs/{log['id']}").status_code == 204
        assert c.get(f"/v1/drive-logs/{log['id']}").status_code == 404
        assert c.delete(f"/v1/drive-logs/{log['id']}").status_code == 404
        assert not (service.data_dir / "drive-logs" / log["id"]).exists()


def test_a_drive_log_in_use_is_not_deleted(service: Service, log_archive) -> None:
    from tests.service.conftest import upload

    with service.client() as c:
        log = upload(c, log_archive)
        job = start_job(c, log["id"], config=LONG)
        busy = c.delete(f"/v1/drive-logs/{log['id']}")
        assert busy.status_code == 409 and job["id"] in busy.json()["detail"]
        assert c.get(f"/v1/drive-logs/{log['id']}").status_code == 200
        assert (service.data_dir / "drive-logs" / log["id"]).is_dir()
        assert c.post(f"/v1/jobs/{job['id']}:cancel").status_code in (200, 202)
        assert wait_state(c, job["id"], ("cancelled",), timeout_s=60)["state"] == "cancelled"
        # Once no queued or running job uses it, it goes.
        assert c.delete(f"/v1/drive-logs/{log['id']}").status_code == 204


def test_an_ended_job_can_be_deleted_with_its_files(
    service: Service, drive_log: dict[str, Any]
) -> None:
    with service.client() as c:
        running = start_job(c, drive_log["id"], config=LONG)
        refused = c.delete(f"/v1/jobs/{running['id']}")
        assert refused.status_code == 409 and "cancel it" in refused.text
        c.post(f"/v1/jobs/{running['id']}:cancel")
        wait_state(c, running["id"], ("cancelled",), timeout_s=60)

        done = wait_state(c, start_job(c, drive_log["id"])["id"], ("succeeded", "failed"))
        assert done["state"] == "succeeded"
        folder = service.storage.job_dir(done["id"])
        assert (folder / "result.json").is_file()
        assert service.redis.exists(f"soac:events:{done['id']}")

        assert c.delete(f"/v1/jobs/{done['id']}").status_code == 204
        assert not folder.exists()
        assert not service.redis.exists(f"soac:events:{done['id']}")
        for path in ("", "/result", "/previews", "/losses", "/events"):
            assert c.get(f"/v1/jobs/{done['id']}{path}").status_code == 404, path
        assert c.delete(f"/v1/jobs/{done['id']}").status_code == 404
        listed = [j["id"] for j in c.get("/v1/jobs", params={"limit": 500}).json()["items"]]
        assert done["id"] not in listed
        assert c.delete(f"/v1/jobs/{running['id']}").status_code == 204
