"""`skytrack`: the command-line entry point.

skytrack sitl    the simulated vehicle behind its PX4-compatible MAVLink endpoint
skytrack demo    start the SITL and fly the MAVSDK demonstration against it
skytrack view    the live camera in a browser, truth and track drawn on top
skytrack probe   subscribe to the camera and print what arrives
skytrack eval    evaluate trackers (OTB / UAV123 / VisDrone) and flight policies (closed loop)
skytrack train   deep Q-learning of the flight policy in the simulator
skytrack bench   benchmarks: lockstep, render, latency, cpu
"""

from __future__ import annotations

import asyncio
import json
import logging
import os
import subprocess
import sys
import time
from pathlib import Path

import typer
from pydantic import ValidationError
from rich.console import Console

from skytrack.agent import WEIGHTS_DIR
from skytrack.agent.config import AgentConfig
from skytrack.agent.policies import FLIGHT_DEFAULT_TRACKER, FLIGHT_TRACKER, POLICIES
from skytrack.agent.trackers import TRACKERS
from skytrack.cli_options import from_dataclass, from_model
from skytrack.service.config import SitlConfig
from skytrack.training.config import Args as TrainArgs
from skytrack.training.config import SiamTrackerArgs, TrackerArgs

TRACKER_NAMES = ", ".join(TRACKERS)
LIVE_POLICIES = ", ".join(name for name, entry in POLICIES.items() if entry.live)
DEFAULT_TRACKERS = (
    f"default: {FLIGHT_DEFAULT_TRACKER}; with --policy dqn, {FLIGHT_TRACKER}, "
    "which its weights were trained through"
)

app = typer.Typer(add_completion=False, no_args_is_help=True, help=__doc__.splitlines()[0])
console = Console(stderr=True, soft_wrap=True)


def _fail(message: str) -> None:
    console.print(f"[bold red]error:[/] {message}")
    raise typer.Exit(2)


def _require_tracker(name: str) -> None:
    """Refuse an unknown tracking unit before any process or flight starts."""
    from skytrack.agent.trackers import TrackerError, make_tracker

    try:
        make_tracker(name)
    except TrackerError as exc:
        _fail(str(exc))


def _require_training_env(
    scenarios: list[str],
    setup: str,
    expert: str | None = None,
    base: str | None = None,
    approach: str = "behind",
) -> None:
    """Refuse unknown scenarios (or ones without a primary target), set-ups, experts, base controllers and
    approaches before any actor starts."""
    from skytrack.sim.scenario import ScenarioError
    from skytrack.training.env import EnvConfig, TrackingEnv

    try:
        config = EnvConfig(
            scenario=tuple(scenarios), setup=setup, expert=expert, base=base, approach=approach
        )
        TrackingEnv(config).close()
    except (ScenarioError, ValueError) as exc:
        _fail(str(exc))


SITL_FLAGS = {  # flag -> SitlConfig field; type, default, help and validation are the field's
    "speed": "speed",
    "seed": "seed",
    "scenario": "scenario",
    "camera": "camera",
    "video": "video",
    "video-target": "video_target",
    "wind-north": "vehicle.wind.north_mps",
    "wind-east": "vehicle.wind.east_mps",
    "gust": "vehicle.wind.gust_std_mps",
    "physics-rate": "vehicle.physics_rate_hz",
    "autopilot-rate": "autopilot_rate_hz",
    "run-dir": "run_dir",
    "params-file": "params_file",
    "reset-params": "reset_params",
    "instance/i": "instance",
    "system-id": "mavlink.system_id",
    "bind-host": "mavlink.bind_host",
    "target-host": "mavlink.target_host",
    "gcs-port": "mavlink.gcs_port",
    "gcs-local-port": "mavlink.gcs_local_port",
    "api-port": "mavlink.api_port",
    "api-local-port": "mavlink.api_local_port",
    "onboard-port": "mavlink.onboard_port",
    "onboard-local-port": "mavlink.onboard_local_port",
    "tcp-port": "mavlink.tcp_port",
    "signing-key": "mavlink.signing_key",
    "zenoh-mode": "zenoh.mode",
    "zenoh-connect": "zenoh.connect",
    "zenoh-listen": "zenoh.listen",
    "multicast-scouting": "zenoh.multicast_scouting",
    "zenoh-config": "zenoh.config_file",
}


@app.command()
@from_model(SitlConfig, SITL_FLAGS)
def sitl(
    config: Path | None = typer.Option(None, "--config", "-c", help="TOML file with any SitlConfig fields."),
    duration: float | None = typer.Option(None, help="Stop after this many simulated seconds."),
    verbose: bool = typer.Option(False, "--verbose", "-v", help="Log MAVLink handling details."),
    *,
    overrides: dict,
) -> None:
    """Run the simulated F450 behind its PX4-compatible MAVLink endpoint until Ctrl-C.

    Every field of SitlConfig (service/config.py) is also set by a TOML file (--config) and by
    SKYTRACK_* environment variables (nested with __, for example SKYTRACK_VEHICLE__WIND__NORTH_MPS=3);
    flags win over the environment, the environment over the file.
    """
    from skytrack.service.sitl import Sitl

    logging.basicConfig(level=logging.DEBUG if verbose else logging.INFO, format="%(name)s: %(message)s")
    try:
        cfg = SitlConfig.load(config, **overrides)
    except (ValidationError, FileNotFoundError, ValueError) as exc:
        _fail(f"bad configuration: {exc}")
    from skytrack.ground.signing import KeyFileError
    from skytrack.service.params import ParamError
    from skytrack.sim.scenario import ScenarioError

    try:
        sim = Sitl(cfg)
    except ScenarioError as exc:
        _fail(f"bad scenario: {exc}")
    except (ParamError, KeyFileError) as exc:
        _fail(str(exc))
    except OSError as exc:
        _fail(f"cannot open the MAVLink ports: {exc}")
    except RuntimeError as exc:
        _fail(str(exc))
    m = cfg.mavlink
    console.print(
        f"skytrack sitl: UDP {m.gcs_local_port}->{m.target_host}:{m.gcs_port}, "
        f"{m.api_local_port}->{m.target_host}:{m.api_port}, "
        f"{m.onboard_local_port}->{m.target_host}:{m.onboard_port}, TCP {m.tcp_port or 'off'}; "
        f"speed x{cfg.speed}, seed {cfg.seed}; scenario {sim.scenario.name}; "
        f"camera {'on' if sim.renderer else 'off'}; log {sim.tlog_path}"
    )
    sim.run(duration)
    console.print(f"skytrack sitl: stopped at t={sim.time_s:.1f} s; flight log {sim.tlog_path}")


@app.command("signing-key")
def signing_key(
    file: Path = typer.Argument(..., help="Where to write the new key (64 hex characters, mode 0600)."),
    force: bool = typer.Option(False, "--force", help="Replace a key file that exists."),
) -> None:
    """Make a random MAVLink 2 signing key for `sitl --signing-key`, the agent and the MAVSDK scripts."""
    from skytrack.ground.signing import new_key, write_key

    if file.exists() and not force:
        _fail(f"{file} exists: keep it, or replace it with --force")
    write_key(file, new_key())
    console.print(f"signing key written to {file}")


@app.command()
def demo(
    flight: str = typer.Option(
        "track", help="track: follow a car for a minute with the agent; square: the offboard square."
    ),
    seconds: float = typer.Option(60.0, help="track: how long the agent follows the car."),
    tracker: str | None = typer.Option(
        None,
        help=f"track: the agent's tracking unit ({DEFAULT_TRACKERS}).",
    ),
    policy: str = typer.Option("pid", help=f"track: the agent's flight policy: {LIVE_POLICIES}."),
    viewer_port: int | None = typer.Option(
        None, help="track: HTTP port of the live viewer while it flies (default 8080 + instance)."
    ),
    instance: int = typer.Option(
        0, min=0, max=1000, help="track: move every port by this, as PX4 SITL's -i N (several demos at once)."
    ),
    run_dir: Path = typer.Option(
        Path("runs/demo"), help="Folder for the flight log, the video, logs and metrics.json."
    ),
    signing_key: Path | None = typer.Option(
        None, help="track: sign every MAVLink link with this key file (make one: skytrack signing-key FILE)."
    ),
) -> None:
    """The whole stack natively: the SITL, the agent and the viewer; take off, follow a car, land; print
    the metrics."""
    if flight not in ("track", "square"):
        _fail(f"unknown flight {flight!r}: track or square")
    if flight == "track":  # refused before anything is made: a refused demo leaves no run folder behind
        from skytrack.agent.policies import POLICIES

        live = ", ".join(n for n, e in POLICIES.items() if e.live)
        if policy in POLICIES and not POLICIES[policy].live:
            _fail(f"policy {policy!r} is for evaluation only (skytrack eval closed-loop); live ones: {live}")
        if policy not in POLICIES:
            _fail(f"unknown policy {policy!r}; known: {live}")
        if tracker is not None and tracker not in TRACKERS:
            _fail(f"unknown tracker {tracker!r}; known: {TRACKER_NAMES}")
    run_dir.mkdir(parents=True, exist_ok=True)
    if flight == "square":
        figures = _demo_square(run_dir)
    else:
        from skytrack.agent.policies import default_tracker
        from skytrack.demo import run as run_demo

        tracker = tracker or default_tracker(policy)
        shown = viewer_port if viewer_port is not None else 8080 + instance
        console.print(
            f"skytrack demo: SITL (car-follow), agent ({tracker}, {policy}) and viewer "
            f"(http://127.0.0.1:{shown}/); "
            f"take off, follow the car for {seconds:.0f} s, land"
        )
        try:
            figures = run_demo(
                run_dir,
                seconds,
                tracker,
                policy,
                viewer_port=viewer_port,
                instance=instance,
                signing_key=signing_key,
            )
        except (RuntimeError, TimeoutError) as exc:
            _fail(f"demo failed: {exc} (logs in {run_dir})")
    console.print("[bold green]demo finished[/]")
    for key, value in figures.items():
        print(f"{key:>24}: {value:.3f}" if isinstance(value, float) else f"{key:>24}: {value}")


def _demo_square(run_dir: Path) -> dict:
    from skytrack.scripts.offboard_square import run as fly_square

    cmd = [
        sys.executable,
        "-m",
        "skytrack",
        "sitl",
        "--run-dir",
        str(run_dir),
        "--params-file",
        str(run_dir / "params.json"),
    ]
    proc = subprocess.Popen(cmd, env={**os.environ, "PYTHONUNBUFFERED": "1"})
    try:
        time.sleep(1.0)
        if proc.poll() is not None:
            _fail(f"the SITL exited at start with code {proc.returncode}")
        figures = asyncio.run(fly_square())
    finally:
        proc.terminate()
        proc.wait(timeout=20)
    logs = sorted(run_dir.glob("*.tlog"))
    if logs:
        figures["flight_log"] = str(logs[-1])
    return figures


# The Zenoh flags of every client command (view, probe, agent), declared once.
ZENOH_MODE = typer.Option("peer", envvar="SKYTRACK_ZENOH_MODE", help="Zenoh mode: peer, client or router.")
ZENOH_CONNECT = typer.Option(
    None,
    envvar="SKYTRACK_ZENOH_CONNECT",
    help="Zenoh endpoint to connect to, repeatable (default tcp/127.0.0.1:7447).",
)
ZENOH_LISTEN = typer.Option(None, help="Zenoh endpoint to listen on (repeatable).")
ZENOH_CONFIG = typer.Option(
    None,
    envvar="SKYTRACK_ZENOH_CONFIG",
    help="Zenoh configuration file (JSON5: TLS, authentication, access control); the flags above win.",
)
ZENOH_MULTICAST = typer.Option(
    False,
    "--multicast-scouting/--no-multicast-scouting",
    help="Look for Zenoh peers by multicast (default off).",
)


def _zenoh(mode, connect, listen, multicast_scouting, config_file=None):
    from skytrack.ground.zenoh_io import DEFAULT_ENDPOINT, ZenohConfig

    if not connect and not listen and not multicast_scouting and config_file is None:
        connect = [DEFAULT_ENDPOINT]  # where `skytrack sitl` listens by default
    try:
        return ZenohConfig(
            mode=mode,
            connect=connect or [],
            listen=listen or [],
            multicast_scouting=multicast_scouting,
            config_file=config_file,
        )
    except ValidationError as exc:
        _fail(f"bad Zenoh configuration: {exc}")


@app.command()
def view(
    port: int = typer.Option(8080, help="HTTP port of the viewer page."),
    host: str = typer.Option(
        "127.0.0.1",
        envvar="SKYTRACK_VIEWER_HOST",
        help="Address the HTTP server binds to (0.0.0.0: every network; the container sets it).",
    ),
    vehicle: str = typer.Option("vehicle1", help="<vehicle> in the Zenoh keys."),
    record: Path | None = typer.Option(
        None, envvar="SKYTRACK_VIEWER_RECORD", help="Also write the annotated frames to this MP4 file."
    ),
    zenoh_mode: str = ZENOH_MODE,
    zenoh_connect: list[str] | None = ZENOH_CONNECT,
    zenoh_listen: list[str] | None = ZENOH_LISTEN,
    multicast_scouting: bool = ZENOH_MULTICAST,
    zenoh_config: Path | None = ZENOH_CONFIG,
    duration: float | None = typer.Option(None, help="Stop after this many seconds."),
) -> None:
    """Serve the live camera (MJPEG over HTTP) with truth and agent boxes drawn on top."""
    from skytrack.viewer import run

    zc = _zenoh(zenoh_mode, zenoh_connect, zenoh_listen, multicast_scouting, zenoh_config)
    console.print(f"skytrack view: http://{host}:{port}/ (Ctrl-C stops)")
    stats = run(zc, host, port, vehicle, record, duration)
    console.print(
        f"skytrack view: {stats['frames_received']} frames received, {stats['frames_served']} served"
        + (f", {stats['frames_recorded']} recorded to {record}" if record else "")
    )


@app.command()
def camera(
    source: str = typer.Option(
        ...,
        "--source",
        envvar="SKYTRACK_CAMERA_SOURCE",
        help="V4L2 device (/dev/video0 or 0), stream URL (rtsp://...) or video file.",
    ),
    vehicle: str = typer.Option("vehicle1", help="<vehicle> in the Zenoh keys."),
    name: str = typer.Option("cam0", "--camera", help="<camera> in the Zenoh keys."),
    width: int | None = typer.Option(None, help="Resize frames to this width (keeping the aspect)."),
    fov: float = typer.Option(
        80.0, help="Horizontal field of view of the lens, degrees (for the intrinsics)."
    ),
    rate: float | None = typer.Option(None, help="Playback rate of a video file, Hz (default: the file's)."),
    loop: bool = typer.Option(False, help="Start a video file over at its end."),
    zenoh_mode: str = ZENOH_MODE,
    zenoh_connect: list[str] | None = typer.Option(None, help="Zenoh endpoint to connect to (repeatable)."),
    zenoh_listen: list[str] | None = typer.Option(
        None, help="Zenoh endpoint to listen on (default tcp/127.0.0.1:7447)."
    ),
    multicast_scouting: bool = ZENOH_MULTICAST,
    zenoh_config: Path | None = ZENOH_CONFIG,
    duration: float | None = typer.Option(None, help="Stop after this many seconds."),
) -> None:
    """Publish a real camera's frames on the simulator's Zenoh keys (the agent and viewer take them
    unchanged)."""
    from skytrack.camera_source import CameraSource, CameraSourceError, run
    from skytrack.ground.zenoh_io import DEFAULT_ENDPOINT

    logging.basicConfig(level=logging.INFO, format="%(name)s: %(message)s")
    zc = _zenoh(
        zenoh_mode,
        zenoh_connect,
        zenoh_listen or ([] if zenoh_connect else [DEFAULT_ENDPOINT]),
        multicast_scouting,
        zenoh_config,
    )
    try:
        stats = run(CameraSource(source, width, fov, rate, loop), zc, vehicle, name, duration)
    except (CameraSourceError, RuntimeError) as exc:
        _fail(str(exc))
    print(json.dumps(stats))


@app.command()
def probe(
    seconds: float = typer.Option(5.0, help="How long to listen after the first frame."),
    vehicle: str = typer.Option("vehicle1", help="<vehicle> in the Zenoh keys."),
    stall: float = typer.Option(0.0, help="Sleep this long in the callback per frame (a slow subscriber)."),
    zenoh_mode: str = ZENOH_MODE,
    zenoh_connect: list[str] | None = ZENOH_CONNECT,
    zenoh_listen: list[str] | None = ZENOH_LISTEN,
    multicast_scouting: bool = ZENOH_MULTICAST,
    zenoh_config: Path | None = ZENOH_CONFIG,
) -> None:
    """Subscribe to the camera and print one JSON line: frames, rate, header checks, latency."""
    from skytrack.probe import main_json

    zc = _zenoh(zenoh_mode, zenoh_connect, zenoh_listen, multicast_scouting, zenoh_config)
    print(main_json(zenoh=zc, seconds=seconds, vehicle=vehicle, stall_s=stall))


eval_app = typer.Typer(help="Evaluate trackers on benchmark sequences.", no_args_is_help=True)
app.add_typer(eval_app, name="eval")


@eval_app.command("tracker")
def eval_tracker(
    data: Path = typer.Option(..., help="Benchmark folder in OTB, UAV123 or VisDrone-SOT layout."),
    tracker: list[str] = typer.Option(
        ["dqn"], help=f"Tracker to run (repeatable): {TRACKER_NAMES} (agent/trackers.py says what each is)."
    ),
    sequence: list[str] | None = typer.Option(None, help="Only these sequences (repeatable)."),
    json_out: Path | None = typer.Option(None, "--json", help="Write the results here as JSON."),
    plots: Path | None = typer.Option(
        None, help="Write success and precision plots (PNG) and the tables (results.md) into this folder."
    ),
    nanotrack_dir: Path | None = typer.Option(
        None, help="Folder with NanoTrack's two ONNX files (default: the shipped ones)."
    ),
    jobs: int = typer.Option(
        1,
        min=1,
        help="Sequences tracked at once on a local Ray, one CPU each (FPS is then measured under load).",
    ),
    address: str | None = typer.Option(
        None,
        envvar="RAY_ADDRESS",
        help="Ray cluster to track on, HEAD:6379 (the data path must exist there).",
    ),
) -> None:
    """One-pass evaluation with got10k's OTB metrics: AUC, precision at 20 px, mean IoU, FPS."""
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn
    from rich.table import Table

    from skytrack.agent.datasets import DatasetError, load_sequences
    from skytrack.agent.evaluation import aggregate, machine, plot, run_sequence, track_sequence, write_json
    from skytrack.agent.trackers import TrackerError, make_tracker

    try:
        sequences = load_sequences(data, sequence)
        trackers = [make_tracker(name, nanotrack_dir) for name in tracker]
    except (DatasetError, TrackerError) as exc:
        _fail(str(exc))
    report = {
        "data": str(data),
        "machine": machine(),
        "sequences": [s.name for s in sequences],
        "trackers": {},
    }
    total = sum(len(s.frames) - 1 for s in sequences) * len(trackers)
    with Progress(
        TextColumn("{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TimeRemainingColumn(),
        console=console,
    ) as progress:
        task = progress.add_task("tracking", total=total)
        if jobs == 1 and not address:
            for t in trackers:
                results = []
                for seq in sequences:
                    progress.update(task, description=f"{t.name:>9} {seq.name:<12}")
                    try:
                        results.append(run_sequence(t, seq, lambda: progress.advance(task)))
                    except DatasetError as exc:
                        _fail(str(exc))
                report["trackers"][t.name] = aggregate(results)
        else:
            from skytrack.training import ray_actors

            calls = [(t.name, seq, nanotrack_dir) for t in trackers for seq in sequences]
            done = {}
            try:
                ray_actors.connect(address, cpus=jobs)
                for (name, seq, _), result in ray_actors.sweep(track_sequence, calls):
                    done[name, seq.name] = result
                    progress.advance(task, len(seq.frames) - 1)
            except ray_actors.RayError as exc:
                _fail(str(exc))
            finally:
                ray_actors.disconnect()
            for t in trackers:
                report["trackers"][t.name] = aggregate([done[t.name, seq.name] for seq in sequences])
    table = Table(title=f"OPE on {len(sequences)} sequences from {data} [{report['machine']}]")
    for col in ("tracker", "AUC", "P@20", "mean IoU", "FPS"):
        table.add_column(col, justify="right")
    for name, r in sorted(report["trackers"].items(), key=lambda kv: -kv[1]["auc"]):
        table.add_row(
            name, f"{r['auc']:.3f}", f"{r['precision20']:.3f}", f"{r['mean_iou']:.3f}", f"{r['fps']:.0f}"
        )
    Console(soft_wrap=True).print(table)
    if json_out:
        write_json(report, json_out)
        console.print(f"results: {json_out}")
    if plots:
        for path in plot(report, plots):
            console.print(f"plot: {path}")


@eval_app.command("detector")
def eval_detector(
    weights: Path = typer.Option(WEIGHTS_DIR / "detector.pt", help="The project's detector weights."),
    onnx: Path | None = typer.Option(None, help="Evaluate an ONNX detector (YOLOv8 layout) instead."),
    scenes: int = typer.Option(
        200, help="Held-out simulator scenes (those `train-detector --seed` holds out)."
    ),
    seed: int = typer.Option(0, help="The training seed whose held-out scenes to use."),
    scenario_light: bool = typer.Option(
        False, help="Light the scenes as their scenarios do, not morning to dusk (hazy or not) as training."
    ),
    json_out: Path | None = typer.Option(None, "--json", help="Write the figures here."),
) -> None:
    """AP50, recall and precision per class of a detector on held-out simulator scenes."""
    import time as _time

    from skytrack.agent.detector import DetectorError, OnnxDetector, SimDetector
    from skytrack.training.detector import evaluate, held_out_scenes

    try:
        det = OnnxDetector(onnx, threshold=0.05) if onnx else SimDetector(weights, threshold=0.05)
    except DetectorError as exc:
        _fail(str(exc))
    views = held_out_scenes(scenes, seed, varied_light=not scenario_light)
    t0 = _time.perf_counter()
    report = evaluate(det.detect, views)
    ms = (_time.perf_counter() - t0) / len(views) * 1000
    for kind, r in report.items():
        console.print(
            f"{kind:>10}: AP50 {r['ap50']:.3f}; at score {r['operating_threshold']}: recall "
            f"{r['recall']:.3f}, "
            f"precision {r['precision']:.3f} ({r['objects']} objects in {len(views)} scenes)"
        )
    console.print(f"{ms:.1f} ms a frame on {_machine()}")
    if json_out:
        json_out.write_text(
            json.dumps(
                {"classes": report, "ms_per_frame": ms, "scenes": len(views), "machine": _machine()}, indent=1
            )
        )


@eval_app.command("closed-loop")
def eval_closed_loop(
    scenario: list[str] = typer.Option(
        ["car-turns"], help="Scenario (repeatable); 'all' for every built-in one."
    ),
    seed: list[int] = typer.Option([0], help="World seed (repeatable)."),
    policy: str = typer.Option(
        "pid", help=f"Policy: {', '.join(POLICIES)}, or oracle (follows the true target)."
    ),
    weights: Path | None = typer.Option(
        None, help="A learned policy's flight weights (from skytrack train; default: its shipped ones)."
    ),
    duration: float = typer.Option(60.0, help="Seconds of sim time per run."),
    tracker: str | None = typer.Option(
        None,
        help=f"Tracking unit the policy sees through (any `eval tracker` name; {DEFAULT_TRACKERS}).",
    ),
    approach: str = typer.Option(
        "behind",
        help="Where the target is selected from: behind (the standoff behind it, facing its way) or anywhere "
        "(drawn per seed around it, facing it, as a user hovering near it would).",
    ),
    json_out: Path | None = typer.Option(None, "--json", help="Write the metrics here as JSON."),
    plots: Path | None = typer.Option(None, help="Top-down trajectory and error plots into this folder."),
    jobs: int = typer.Option(
        1, min=1, help="Runs flown at once on a local Ray, one CPU each (the runs are independent)."
    ),
    address: str | None = typer.Option(
        None, envvar="RAY_ADDRESS", help="Ray cluster to fly the runs on, HEAD:6379 (instead of --jobs)."
    ),
) -> None:
    """Fly a policy in closed loop (lockstep, in process) and measure how well it keeps the target in view."""
    from rich.progress import Progress

    from skytrack.sim.scenario import ScenarioError, builtin_names, load_scenario
    from skytrack.training.closed_loop import POLICIES as FLOWN
    from skytrack.training.closed_loop import TRACKER_STATES, plot_traces, run_episode, summarise

    if policy not in FLOWN:
        _fail(f"unknown policy {policy!r}; known: {', '.join(FLOWN)}")
    from skytrack.agent.policies import default_tracker

    tracker = tracker or (
        default_tracker(policy) if policy in POLICIES else FLIGHT_DEFAULT_TRACKER
    )  # the oracle sees the truth
    _require_tracker(tracker)
    if POLICIES.get(policy) and POLICIES[policy].weights is not None:
        from skytrack.agent.policies import require_weights

        weights = weights or POLICIES[policy].weights
        try:
            require_weights(weights)
        except ValueError as exc:
            _fail(str(exc))
    from skytrack.training.env import APPROACHES

    if approach not in APPROACHES:
        _fail(f"unknown approach {approach!r}; known: {', '.join(APPROACHES)}")
    names = builtin_names() if scenario == ["all"] else scenario
    try:
        for name in names:
            if load_scenario(name).primary_target is None:
                _fail(f"scenario {name!r} names no primary_target")
    except ScenarioError as exc:
        _fail(str(exc))
    runs = [(policy, name, s, duration, tracker, weights, approach) for name in names for s in seed]
    with Progress(console=console) as progress:
        task = progress.add_task(f"closed loop: {policy}", total=len(runs))
        if jobs == 1 and not address:
            traces = []
            for run in runs:
                progress.update(task, description=f"{policy} {run[1]} seed {run[2]}")
                traces.append(run_episode(*run))
                progress.advance(task)
        else:
            from skytrack.training import ray_actors

            # the runs are independent: Ray tasks, on a local Ray of `jobs` CPUs or over the cluster
            try:
                ray_actors.connect(address, cpus=jobs)
                done = {}
                for run, trace in ray_actors.sweep(run_episode, runs):
                    done[run] = trace
                    progress.advance(task)
            except ray_actors.RayError as exc:
                _fail(str(exc))
            finally:
                ray_actors.disconnect()
            traces = [done[run] for run in runs]  # in the runs' order, whatever order they finished in
    report = {
        "policy": policy,
        "tracker": tracker,
        "duration_s": duration,
        "approach": approach,
        **summarise(traces),
    }
    o = report["overall"]
    print(
        f"{policy}: in view {o['in_view_fraction']:.1%} "
        f"(in the frame, hidden or not, {o['in_frame_fraction']:.1%}), "
        f"centre error {o['mean_center_error']}, "
        f"box-size error {o['box_size_error']}, first loss {o['time_to_first_loss_s']} s, "
        f"crashes {o['crashes']}, geofence breaches {o['geofence_breaches']} ({len(traces)} runs)"
    )
    print(
        "where the time went: "
        + ", ".join(f"{state.replace('_', ' ')} {o['time_' + state]:.1%}" for state in TRACKER_STATES)
    )
    print(
        f"drifts onto something else {o['drifts']} ({o['drifts_at_redetection']} began at a re-detection "
        f"jump); re-detection jumps {o['redetections']}, {o['redetections_onto_target']} onto the target"
    )
    if json_out:
        json_out.parent.mkdir(parents=True, exist_ok=True)
        json_out.write_text(json.dumps(report, indent=1))
    if plots:
        for p in plot_traces(traces, plots):
            console.print(f"plot: {p}")


@eval_app.command("compare")
def eval_compare(
    before: Path = typer.Argument(..., help="A closed-loop report (eval closed-loop --json): the baseline."),
    after: Path = typer.Argument(..., help="Another, of the same runs flown with the change."),
    changed: float = typer.Option(1.0, min=0.0, help="List the runs whose in view changed by more points."),
    json_out: Path | None = typer.Option(None, "--json", help="Write the comparison here as JSON."),
) -> None:
    """Compare two closed-loop reports run by run: in view paired by scenario and seed, with its standard
    error (a gain of at least one is one the runs can tell from a re-roll), the runs that changed, centre
    error and crashes."""
    from rich.table import Table

    from skytrack.training.closed_loop_compare import ReportError, compare, load_report

    try:
        result = compare(load_report(before), load_report(after), changed=changed)
    except ReportError as exc:
        _fail(str(exc))

    def label(side: dict) -> str:
        return f"{side.get('policy')} through {side.get('tracker')}"

    def se(value: float | None) -> str:
        return "-" if value is None else f"{value:.2f}"

    table = Table(
        title=f"in view: {label(result['after'])} ({after.name}) against {label(result['before'])} "
        f"({before.name})"
    )
    for column in ("scenario", "runs", "before %", "after %", "paired", "SE", f"changed by > {changed:g}"):
        table.add_column(column)
    rows = [*result["per_scenario"].items(), ("all", result["overall"])]
    for name, r in rows:
        table.add_row(
            name,
            str(r["runs"]),
            f"{r['in_view_before']:.2f}",
            f"{r['in_view_after']:.2f}",
            f"{r['paired_mean']:+.2f}",
            se(r["standard_error"]),
            ", ".join(
                f"{c['run'].split('/seed')[-1]} {c['before']:.1f}->{c['after']:.1f}" for c in r["changed"]
            )
            if name != "all"
            else str(len(r["changed"])),
        )
    console.print(table)
    o = result["overall"]
    ce = [("-" if v is None else f"{v:.3f}") for v in (o["centre_error_before"], o["centre_error_after"])]
    print(
        f"paired {o['paired_mean']:+.2f} points (standard error {se(o['standard_error'])}) "
        f"over {o['runs']} runs; {o['better_by_big']} better and {o['worse_by_big']} worse by more than 10; "
        f"centre error {ce[0]} -> {ce[1]} (lower in {o['centre_error_lower_in']}); "
        f"crashes and geofence breaches {o['crashes_before']} -> {o['crashes_after']}"
    )
    durations = (result["before"]["duration_s"], result["after"]["duration_s"])
    if durations[0] != durations[1]:
        print(
            f"the reports' runs lasted {durations[0]} and {durations[1]} s: their figures differ by that too"
        )
    for side, runs in (("before", result["only_before"]), ("after", result["only_after"])):
        if runs:
            print(f"{len(runs)} runs only in the {side} report, not compared: {', '.join(runs[:5])}")
    if json_out:
        json_out.parent.mkdir(parents=True, exist_ok=True)
        json_out.write_text(json.dumps(result, indent=1))


AGENT_FIELDS = [
    "mavlink",
    "vehicle",
    "tracker",
    "policy",
    "altitude_m",
    "signing_key",
    "status_file",
    "detector",
    "auto_acquire",
]


@app.command()
@from_dataclass(AgentConfig, AGENT_FIELDS, rename={"altitude_m": "altitude"}, envvar_prefix="SKYTRACK_AGENT_")
def agent(
    zenoh_mode: str = ZENOH_MODE,
    zenoh_connect: list[str] | None = ZENOH_CONNECT,
    zenoh_listen: list[str] | None = ZENOH_LISTEN,
    multicast_scouting: bool = ZENOH_MULTICAST,
    zenoh_config: Path | None = ZENOH_CONFIG,
    duration: float | None = typer.Option(None, help="Stop after this many seconds."),
    *,
    args: AgentConfig,
) -> None:
    """The companion computer: track what a ground station selects and fly to keep it in view."""
    import dataclasses

    from skytrack.agent.live import LiveAgent

    logging.basicConfig(level=logging.INFO, format="%(name)s: %(message)s")
    zc = _zenoh(zenoh_mode, zenoh_connect, zenoh_listen, multicast_scouting, zenoh_config)
    try:
        live = LiveAgent(dataclasses.replace(args, zenoh=zc))
    except (ValueError, RuntimeError) as exc:
        _fail(str(exc))
    console.print(
        f"skytrack agent: MAVLink {args.mavlink}, camera {args.vehicle}; waiting for a track command"
    )
    summary = live.run(duration)
    print(json.dumps(summary))


health_app = typer.Typer(help="Healthchecks for containers: exit 0 when healthy.", no_args_is_help=True)
app.add_typer(health_app, name="health")


@health_app.command("sitl")
def health_sitl(
    url: str = typer.Option("tcp:127.0.0.1:5760", help="MAVLink URL of the SITL."),
    timeout: float = typer.Option(3.0, help="Seconds to wait for the autopilot's status."),
    signing_key: Path | None = typer.Option(
        None, envvar="SKYTRACK_MAVLINK__SIGNING_KEY", help="The SITL's signing key file, if it has one."
    ),
) -> None:
    """Healthy when the autopilot is ready to arm (its pre-arm checks pass, as SYS_STATUS reports)."""
    from skytrack.health import sitl_ready

    ok, why = sitl_ready(url, timeout, signing_key)
    print(why)
    raise typer.Exit(0 if ok else 1)


@health_app.command("agent")
def health_agent(
    status_file: Path = typer.Option(
        Path("/runs/agent-status.json"),
        envvar="SKYTRACK_AGENT_STATUS_FILE",
        help="The status file the agent writes.",
    ),
    max_age: float = typer.Option(3.0, help="Frames must have arrived within this many seconds."),
) -> None:
    """Healthy when the agent receives camera frames (read from the status file it writes)."""
    from skytrack.health import agent_receiving

    ok, why = agent_receiving(status_file, max_age)
    print(why)
    raise typer.Exit(0 if ok else 1)


@app.command("train-detector")
def train_detector(
    images: int = typer.Option(4000, help="Training scenes to render."),
    epochs: int = typer.Option(20, help="Passes over them."),
    eval_images: int = typer.Option(200, help="Held-out scenes (other seeds) for the AP figures."),
    seed: int = typer.Option(0, help="Seed of the scenes and of the network's initialisation."),
    out: Path = typer.Option(
        WEIGHTS_DIR / "detector.pt", help="Where the weights go (a .json report beside)."
    ),
) -> None:
    """Train the acquisition detector (cars, pedestrians) on simulator frames; prints held-out AP50.

    The shipped agent/weights/detector.pt was made by this command with its defaults.
    """
    from skytrack.training.detector import train as train_det

    report = train_det(
        images=images,
        epochs=epochs,
        eval_images=eval_images,
        seed=seed,
        out=out,
        progress=lambda line: console.print(line),
    )
    for kind, r in report["held_out"].items():
        console.print(
            f"{kind:>10}: AP50 {r['ap50']:.3f}, recall {r['recall']:.3f}, precision {r['precision']:.3f} "
            f"({r['objects']} objects)"
        )
    console.print(
        f"weights: {report['weights']} ({report['parameters']} parameters, {report['seconds']:.0f} s)"
    )


TRACKER_TRAIN_FIELDS = [
    "pretrain_sequences", "rl_sequences", "test_sequences", "frames", "epochs", "seed", "out", "pretrained",
    "loose",
]  # fmt: skip


SIAM_TRAIN_FIELDS = [
    "data", "sim_sequences", "frames", "strides", "expert_mixes", "epochs", "rl_passes", "seed", "refine",
    "out",
]  # fmt: skip


@app.command("train-tracker")
@from_dataclass(SiamTrackerArgs, SIAM_TRAIN_FIELDS)
def train_tracker(*, args: SiamTrackerArgs) -> None:
    """Train the tracker's Q-network (dqn) on real clips (--data, never the evaluation clips) and simulator
    sequences: supervised pretraining on the expert's decisions, then Q-learning.

    See docs/tracking.md for how the shipped agent/weights/siam_dqn.npz was made.
    """
    from skytrack.agent.datasets import DatasetError
    from skytrack.training.siam_tracker import train as train_siam

    try:
        train_siam(args, progress=lambda line: console.print(line))
    except DatasetError as e:
        typer.echo(f"error: {e}", err=True)
        raise typer.Exit(2) from None


@app.command("train-cf-tracker")
@from_dataclass(TrackerArgs, TRACKER_TRAIN_FIELDS)
def train_cf_tracker(*, args: TrackerArgs) -> None:
    """Train the correlation-filter box-action tracker (cf-dqn) on simulator sequences: pretraining on
    expert actions, then Q-learning.

    See docs/tracking.md for how the shipped agent/weights/tracker_dqn.npz was made.
    """
    from skytrack.training.tracker import train as train_trk

    out = args.out
    report = train_trk(args, progress=lambda line: console.print(line))
    for name, r in report["held_out"].items():
        console.print(
            f"{name:>15}: held-out AUC {r['auc']:.3f}, P@20 {r['precision20']:.3f}, {r['fps']:.0f} FPS"
        )
    console.print(f"weights: {out} ({report['parameters']} parameters, {report['seconds']:.0f} s)")


@app.command("train-refiner")
def train_refiner(
    sequences: int = typer.Option(360, min=1, help="Rendered sequences for the training crops."),
    test_sequences: int = typer.Option(
        40, min=1, help="Held-out sequences (other seeds) for the IoU figures."
    ),
    frames: int = typer.Option(60, min=1, help="Frames per sequence (10 a second)."),
    epochs: int = typer.Option(12, min=1, help="Passes over the training crops."),
    seed: int = typer.Option(0, help="Seed of the sequences, the boxes and the network's initialisation."),
    out: Path = typer.Option(
        WEIGHTS_DIR / "refiner.npz", help="Where the weights go (a .json report beside)."
    ),
) -> None:
    """Train the box refiner the DQN tracker reads its box's edges with, on simulator crops.

    See the README for how the shipped agent/weights/refiner.npz was made.
    """
    from skytrack.training.refiner import train as train_ref

    report = train_ref(
        sequences=sequences,
        test_sequences=test_sequences,
        frames=frames,
        epochs=epochs,
        seed=seed,
        out=out,
        progress=lambda line: console.print(line),
    )
    r = report["held_out"]
    console.print(
        f"held-out IoU of perturbed boxes {r['iou_before']:.3f} -> {r['iou_after']:.3f}; weights: {out} "
        f"({report['parameters']} parameters, {report['seconds']:.0f} s)"
    )


@app.command("make-sequences")
def make_sequences(
    out: Path = typer.Argument(
        ..., help="Folder to write, in OTB layout (SEQ/img/0001.jpg, SEQ/groundtruth_rect.txt)."
    ),
    count: int = typer.Option(40, help="How many sequences."),
    frames: int = typer.Option(60, help="Frames per sequence (10 a second)."),
    seed: int = typer.Option(
        10_000, help="Seed; 10000 gives the test set of `train-tracker` and `train-cf-tracker`."
    ),
    loose: float = typer.Option(
        1.4,
        min=1.0,
        help="Grow each sequence's boxes by its own factor, 1 to this, per axis "
        "(benchmark annotators' looser boxes; 1: the renderer's tight truth).",
    ),
) -> None:
    """Render labelled tracking sequences from the simulator, for `skytrack eval tracker --data`."""
    import cv2
    import numpy as np

    from skytrack.training.tracker import SequenceMaker

    maker = SequenceMaker(seed, loose)
    for _ in range(count):
        seq = maker.sequence(frames)
        (out / seq.name / "img").mkdir(parents=True, exist_ok=True)
        for i, image in enumerate(seq.images, 1):
            cv2.imwrite(str(out / seq.name / "img" / f"{i:04d}.jpg"), image, [cv2.IMWRITE_JPEG_QUALITY, 92])
        lines = [",".join("nan" if np.isnan(v) else f"{v:.1f}" for v in row) for row in seq.groundtruth]
        (out / seq.name / "groundtruth_rect.txt").write_text("\n".join(lines) + "\n")
    console.print(f"{count} sequences of {frames} frames in {out}")


TRAIN_FIELDS = [  # the training Args offered as flags; their type, default and help are the fields'
    "run_dir",
    "scenarios",
    "tracker",
    "total_timesteps",
    "num_envs",
    "actor_steps",
    "episode_s",
    "image_scale",
    "setup",
    "approach",
    "seed",
    "learning_rate",
    "buffer_size",
    "seq_len",
    "batch_size",
    "learning_starts",
    "target_network_frequency",
    "train_frequency",
    "exploration_fraction",
    "start_e",
    "end_e",
    "double_dqn",
    "expert",
    "base",
    "expert_margin_weight",
    "expert_steps",
    "checkpoint_every",
    "resume",
    "init",
    "held_out",
    "address",
    "progress",
]


@app.command()
@from_dataclass(TrainArgs, TRAIN_FIELDS, rename={"scenarios": "scenario"})
def train(*, args: TrainArgs) -> None:
    """Train the flight policy with deep Q-learning in the lockstep simulator (skytrack/training/dqn.py)."""
    from skytrack.training.dqn import train as run_training

    if args.resume is not None and not args.resume.is_file():
        _fail(f"checkpoint {args.resume} does not exist")
    _require_training_env(list(args.scenarios), args.setup, args.expert, args.base, args.approach)
    _require_tracker(args.tracker)
    if args.init is not None and not args.init.is_file():
        _fail(f"weights {args.init} do not exist")
    from skytrack.training.ray_actors import RayError

    try:
        result = run_training(args)
    except RayError as exc:
        _fail(str(exc))
    print(
        f"trained {result['global_step']} steps, {result['episodes']} episodes, {result['sps']:.0f} steps/s "
        f"on {result['nodes']} node(s), {result['actor_restarts']} actor restart(s); weights "
        f"{result['weights']}"
    )


bench_app = typer.Typer(help="Benchmarks that print figures (see README: Benchmarks).", no_args_is_help=True)
app.add_typer(bench_app, name="bench")


def _machine() -> str:
    import platform

    return f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores"


@bench_app.command("lockstep")
def bench_lockstep(
    seconds: float = typer.Option(60.0, help="Simulated seconds to fly."),
    repeats: int = typer.Option(3, help="Runs; the best is reported."),
) -> None:
    """Lockstep real-time factor of physics + autopilot (no camera, no MAVLink), on one core."""
    from skytrack.service.bench import realtime_factor

    results = [realtime_factor(seconds) for _ in range(repeats)]
    best = max(results, key=lambda r: r["realtime_factor"])
    for r in results:
        console.print(
            f"  run: {r['realtime_factor']:.1f}x real time ({r['us_per_step']:.1f} us per physics step)"
        )
    print(
        f"lockstep physics+autopilot: {best['realtime_factor']:.1f}x real time "
        f"({best['us_per_step']:.1f} us per 250 Hz physics step, {seconds:.0f} s simulated) [{_machine()}]"
    )


@bench_app.command("flood")
def bench_flood(
    frames: int = typer.Option(1_000_000, min=1, help="Malformed frames to throw."),
    seed: int = typer.Option(0, help="Seed of the frames drawn."),
) -> None:
    """A flood of malformed MAVLink at a hovering vehicle: crashes, memory growth, drift."""
    from skytrack.service.flood import flood

    r = flood(frames, seed)
    kinds = ", ".join(f"{k} {v}" for k, v in r["by_kind"].items())
    print(
        f"flood: {r['frames']} frames ({kinds}) in {r['wall_seconds']:.0f} s "
        f"({r['frames_per_second']:.0f}/s), "
        f"{r['sim_seconds']:.0f} s simulated; crashes {r['crashes']}"
        + (f" ({r['crash']})" if r["crash"] else "")
        + f"; memory {r['rss_warm_mb']:.1f} -> {r['rss_end_mb']:.1f} MB ({r['memory_growth_pct']:+.1f} %); "
        f"drift {r['drift_horizontal_m']:.3f} m horizontal, {r['drift_vertical_m']:.3f} m vertical; "
        f"{'still holding' if r['still_holding'] else 'NOT holding'}; endpoint {r['endpoint']} [{_machine()}]"
    )
    raise typer.Exit(0 if r["crashes"] == 0 and r["still_holding"] else 1)


@bench_app.command("soak")
def bench_soak(
    sim_seconds: float = typer.Option(3600.0, min=60.0, help="Simulated seconds to fly."),
    speed: float = typer.Option(10.0, help="Real-time factor of the SITL."),
    run_dir: Path = typer.Option(Path("runs/soak"), help="Folder for its flight log."),
) -> None:
    """`skytrack sitl` flying an offboard square for a long time: memory growth and the flight log."""
    from skytrack.service.flood import soak

    r = soak(sim_seconds, speed, run_dir)
    print(
        f"soak: {r['sim_seconds']:.0f} s simulated in {r['wall_seconds']:.0f} s (x{r['speed_achieved']:.1f}, "
        f"{r['offboard_pct']:.0f} % of it in OFFBOARD); "
        f"memory {r['rss_warm_mb']:.1f} -> {r['rss_end_mb']:.1f} MB ({r['memory_growth_pct']:+.1f} %); "
        f"flight log {r['log_messages']} messages over {r['log_covers_s']:.0f} s, longest gap "
        f"{r['log_longest_gap_s']:.2f} s, {r['log_bad_frames']} bad frames: "
        f"{'complete' if r['log_complete'] else 'INCOMPLETE'} [{_machine()}]"
    )
    raise typer.Exit(0 if r["log_complete"] and r["memory_growth_pct"] < 5.0 else 1)


@bench_app.command("train")
@from_dataclass(
    TrainArgs, ["tracker", "image_scale", "scenarios", "setup", "address"], rename={"scenarios": "scenario"}
)
def bench_train(
    steps: int = typer.Option(
        6_000, min=1_000, help="Environment steps to time, over all environments (learning starts at 500)."
    ),
    workers: str = typer.Option(
        "2", help="Environment actors, comma-separated: one measurement each (e.g. 1,2)."
    ),
    *,
    args: TrainArgs,
) -> None:
    """Training throughput, environment steps per second: `skytrack train`'s own loop (epsilon-greedy from a
    fresh network, so episodes are as short as a run's first ones), with learning from the first steps and
    without any."""
    import dataclasses
    import tempfile

    from skytrack.training import ray_actors
    from skytrack.training.dqn import train as run_training

    try:
        counts = [int(w) for w in workers.split(",")]
        assert counts and min(counts) >= 1
    except (ValueError, AssertionError):
        _fail(f"--workers {workers!r}: positive whole numbers, comma-separated (e.g. 1,2)")
    _require_tracker(args.tracker)
    _require_training_env(list(args.scenarios), args.setup)
    try:
        joined = ray_actors.connect(args.address, cpus=max([os.cpu_count() or 1, *counts]))
    except ray_actors.RayError as exc:
        _fail(str(exc))
    for n in counts:
        for learn in (True, False):
            with tempfile.TemporaryDirectory() as tmp:
                run = dataclasses.replace(
                    args,
                    run_dir=Path(tmp),
                    total_timesteps=steps,
                    num_envs=n,
                    learning_starts=500 if learn else steps + 1,
                    checkpoint_every=10 * steps,
                    progress=False,
                )
                r = run_training(run)
            print(
                f"train: {r['sps']:.0f} environment steps/s, {n} worker(s) on Ray ({joined}), {args.tracker} "
                "at "
                f"{args.image_scale:g} scale, {args.setup} set-up, "
                f"learning {'on' if learn else 'off'}, {r['episodes']} episodes in {steps} steps "
                f"[{_machine()}]"
            )


@bench_app.command("render")
def bench_render(
    frames: int = typer.Option(600, help="Frames to render."),
    scenario: str = typer.Option("car-turns", help="Scenario to render."),
) -> None:
    """Camera render rate on one core, with and without pixel noise."""
    from skytrack.service.bench import render_rate

    for noise in (True, False):
        r = render_rate(frames, scenario, noise)
        print(
            f"render {r['width']}x{r['height']} ({scenario}, noise {'on' if noise else 'off'}): "
            f"{r['fps']:.0f} frames/s on one core ({r['ms_per_frame']:.2f} ms per frame) [{_machine()}]"
        )


@bench_app.command("latency")
def bench_latency(seconds: float = typer.Option(20.0, help="Seconds to measure.")) -> None:
    """Publish-to-receive latency of 640x480 frames across processes over Zenoh on loopback."""
    from skytrack.service.bench import zenoh_latency

    r = zenoh_latency(seconds)
    print(
        f"zenoh 640x480 BGR frames, SITL -> probe process: p50 {r['latency_ms_p50']:.2f} ms, "
        f"p99 {r['latency_ms_p99']:.2f} ms, max {r['latency_ms_max']:.2f} ms over {r['frames']} frames "
        f"({r['rate_wall_hz']:.1f} Hz, {r['dropped']} dropped) [{_machine()}]"
    )


@bench_app.command("cpu")
def bench_cpu(seconds: float = typer.Option(20.0, help="Seconds to measure.")) -> None:
    """CPU load of `skytrack sitl` in real time with the camera at 30 Hz and subscribers attached."""
    from skytrack.service.bench import sitl_cpu

    for viewer in (False, True):
        r = sitl_cpu(seconds, with_viewer=viewer)
        what = "raw + JPEG subscribers" if viewer else "a raw-frame subscriber"
        print(f"skytrack sitl, real time, camera 30 Hz, {what}: {r['cores']:.2f} cores [{_machine()}]")


if __name__ == "__main__":
    app()


TRAIN_EXTRA = {
    "gymnasium",
    "tensorboard",
    "matplotlib",
    "ray",
}  # the [train] extra: training, closed loop, plots


def main() -> None:
    """The console script: `app`, with a clear word when a command needs the [train] extra."""
    try:
        app()
    except ModuleNotFoundError as exc:
        if (exc.name or "").split(".")[0] not in TRAIN_EXTRA:
            raise
        console.print(
            f"[bold red]error:[/] this command needs {exc.name}, part of the training extra: "
            "pip install 'skytrack\\[train]'"
        )
        raise SystemExit(2) from None
