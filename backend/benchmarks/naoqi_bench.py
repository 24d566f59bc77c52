"""`pepper-grasp bench naoqi`: the NAOqi link measured against a virtual Pepper on loopback."""

from __future__ import annotations

import time

import numpy as np

from backend.config import Settings

IMAGES = 60
CALLS = 300
WATCHDOG_TRIALS = 5


def _ms(samples: list[float]) -> dict:
    values = np.array(samples) * 1e3
    return {"median": round(float(np.median(values)), 3), "p95": round(float(np.percentile(values, 95)), 3)}


def run_naoqi_bench(settings: Settings | None = None) -> dict:
    from robot_adapters.qi_runtime import load_qi

    qi = load_qi()
    from robot_adapters.naoqi.adapter import NaoqiRobotAdapter, decode_image_reply
    from robot_adapters.virtual_naoqi.process import running_virtual_pepper

    settings = settings or Settings()
    report: dict = {
        "endpoint": "virtual Pepper on loopback (tcp)",
        "watchdog_timeout_s": settings.robot.watchdog_timeout_s,
    }
    with running_virtual_pepper() as (_, url):
        # Raw libqi timings, on a session of our own (which also watches without renewing the watchdog).
        raw = qi.Session()
        connect_t0 = time.perf_counter()
        raw.connect(url)
        report["connect_ms"] = round((time.perf_counter() - connect_t0) * 1e3, 2)
        motion, video = raw.service("ALMotion"), raw.service("ALVideoDevice")
        calls = []
        for _ in range(CALLS):
            t0 = time.perf_counter()
            motion.robotIsWakeUp()
            calls.append(time.perf_counter() - t0)
        handle = video.subscribeCamera("bench", 0, 1, 11, 15)
        deadline = time.monotonic() + 5.0
        while video.getImageRemote(handle) is None and time.monotonic() < deadline:
            time.sleep(1 / 30)  # null until the stream's first image; from here on it is running
        images = []
        for _ in range(IMAGES):
            t0 = time.perf_counter()
            decode_image_reply(video.getImageRemote(handle))
            images.append(time.perf_counter() - t0)
            time.sleep(1 / 30)
        video.unsubscribe(handle)

        robot = NaoqiRobotAdapter(url, settings=settings.naoqi, robot=settings.robot)
        robot.connect()
        robot.wake_up()  # connecting leaves it in rest
        robot.select_camera("top")
        frames = []
        for _ in range(20):
            t0 = time.perf_counter()
            robot.camera_frame()
            frames.append(time.perf_counter() - t0)
        latencies = []
        for _ in range(WATCHDOG_TRIALS):
            robot.move_toward(0.1, 0.0, 0.0)
            quiet_from = time.perf_counter()  # the controller goes silent now
            while motion.moveIsActive():
                time.sleep(0.002)
                if time.perf_counter() - quiet_from > 5.0:
                    break
            latencies.append(time.perf_counter() - quiet_from)
            robot.resume()
            robot.move_toward(0.0, 0.0, 0.0)
        robot.close()
        raw.close()
    image = _ms(images)
    call = _ms(calls)
    report.update(
        {
            "image_size_px": [320, 240],
            "image_ms_median": image["median"],
            "image_ms_p95": image["p95"],
            "call_ms_median": call["median"],
            "call_ms_p95": call["p95"],
            "camera_frame_ms_median": _ms(frames)["median"],  # image plus the joint angles and odometry it was taken at
            "watchdog_stop_latency_s_median": round(float(np.median(latencies)), 3),
            "watchdog_stop_latency_s_max": round(float(np.max(latencies)), 3),
        }
    )
    return report
