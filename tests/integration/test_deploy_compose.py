"""docker-compose.yml and the Dockerfile, checked for real without a Docker engine.

Every compose service's exact command and environment runs as a local process (hostnames and
the router port mapped to an ephemeral loopback port), must come alive on the bus, pass its own
healthcheck command, and exit cleanly on SIGTERM. ``docker compose config`` runs where a Docker
client with compose exists.
"""

from __future__ import annotations

import argparse
import fcntl
import importlib.util
import os
import pty
import re
import shlex
import shutil
import signal
import struct
import subprocess
import sys
import termios
import threading
import time
from pathlib import Path

import pytest

from schemas import MESSAGE_FOR_KEY, keys
from services.cli import COMMANDS
from tests.helpers import Collector, free_port, wait_for

yaml = pytest.importorskip("yaml", reason="PyYAML is a test dependency (requirements-dev.txt)")

ROOT = Path(__file__).resolve().parents[2]
COMPOSE_FILE = ROOT / "docker-compose.yml"
DOCKERFILE = ROOT / "Dockerfile"
INSTALL_COMMAND = "pip install -r requirements.txt && pip install --no-deps ."
ROUTER_ENDPOINT = re.compile(r"tcp/(?:router|0\.0\.0\.0|127\.0\.0\.1|localhost):7447")
ENV_REF = re.compile(r"\$\{([A-Za-z_][A-Za-z0-9_]*)(?:(:?-)([^}]*))?\}")
CONTAINER_DEVICE = "/dev/rplidar"
EXTRA_CHECK = {"sim": keys.SIM_TRUTH, "a1m8": keys.A1M8_STATUS, "safety": keys.SAFETY_STATUS,
               "explore": keys.EXPLORE_STATUS}  # a message each service must publish


# ------------------------------------------------------------------ compose file as compose reads it


def interpolate(value, env: dict[str, str]):
    """Compose's ``${VAR}``, ``${VAR:-default}``, ``${VAR-default}`` and ``$$`` on every string."""
    if isinstance(value, dict):
        return {k: interpolate(v, env) for k, v in value.items()}
    if isinstance(value, list):
        return [interpolate(v, env) for v in value]
    if not isinstance(value, str):
        return value

    def sub(match: re.Match) -> str:
        name, op, default = match.groups()
        current = env.get(name)
        if op == ":-":
            return current if current else default
        if op == "-":
            return current if current is not None else default
        return current or ""

    return ENV_REF.sub(sub, value.replace("$$", "\0")).replace("\0", "$")


def load_compose(env: dict[str, str] | None = None) -> dict:
    return interpolate(yaml.safe_load(COMPOSE_FILE.read_text()), env or {})


def service_command(spec: dict) -> list[str]:
    command = spec["command"]
    return shlex.split(command) if isinstance(command, str) else [str(c) for c in command]


def service_environment(spec: dict) -> dict[str, str]:
    env = spec.get("environment") or {}
    if isinstance(env, list):
        env = dict(item.split("=", 1) for item in env)
    return {str(k): "" if v is None else str(v) for k, v in env.items()}


def healthcheck_command(spec: dict) -> list[str]:
    test = spec["healthcheck"]["test"]
    assert test[0] in ("CMD", "CMD-SHELL"), test
    return shlex.split(test[1]) if test[0] == "CMD-SHELL" else [str(t) for t in test[1:]]


# ------------------------------------------------------------------ running a service locally


def localize(values: list[str] | dict[str, str], port: int, device: str):
    """Map the compose network to loopback: router endpoints -> the test port, the device path."""
    def one(text: str) -> str:
        return ROUTER_ENDPOINT.sub(f"tcp/127.0.0.1:{port}", text).replace(CONTAINER_DEVICE, device)

    if isinstance(values, dict):
        return {k: one(v) for k, v in values.items()}
    return [one(v) for v in values]


def base_env() -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if not k.startswith("LASERNAV_")}
    env["PYTHONPATH"] = str(ROOT) + os.pathsep + env.get("PYTHONPATH", "")
    env["PYTHONUNBUFFERED"] = "1"
    return env


def lasernav_argv(argv: list[str]) -> list[str]:
    """The image's ENTRYPOINT is `lasernav`; locally that is this interpreter's `-m services.cli`."""
    return [sys.executable, "-m", "services.cli", *argv]


class LocalService:
    """One compose service run as a local process (optionally on a pseudo-terminal, like `tty: true`)."""

    def __init__(self, name: str, spec: dict, port: int, log_dir: Path, device: str = "/nonexistent/rplidar"):
        self.name = name
        self.env = localize(service_environment(spec), port, device)
        self.argv = localize(service_command(spec), port, device)
        self.health = localize(healthcheck_command(spec), port, device) if "healthcheck" in spec else None
        self.log_path = log_dir / f"compose-{name}.log"
        env = {**base_env(), **self.env}
        self._master = None
        if spec.get("tty"):
            master, slave = pty.openpty()
            fcntl.ioctl(slave, termios.TIOCSWINSZ, struct.pack("HHHH", 40, 120, 0, 0))
            self.popen = subprocess.Popen(lasernav_argv(self.argv), stdin=slave, stdout=slave, stderr=slave,
                                          env=env, cwd=ROOT, start_new_session=True)
            os.close(slave)
            self._master = master
            self._drain = threading.Thread(target=self._drain_pty, daemon=True)
            self._drain.start()
        else:
            with open(self.log_path, "wb") as handle:
                self.popen = subprocess.Popen(lasernav_argv(self.argv), stdin=subprocess.DEVNULL, stdout=handle,
                                              stderr=subprocess.STDOUT, env=env, cwd=ROOT)

    def _drain_pty(self) -> None:
        with open(self.log_path, "wb") as handle:
            while True:
                try:
                    data = os.read(self._master, 65536)
                except OSError:
                    return
                if not data:
                    return
                handle.write(data)

    def log(self) -> str:
        return self.log_path.read_text(errors="replace") if self.log_path.exists() else ""

    def healthcheck(self) -> subprocess.CompletedProcess:
        env = {**base_env(), **self.env}
        return subprocess.run(lasernav_argv(self.health[1:]), capture_output=True, text=True, env=env, cwd=ROOT,
                              timeout=30, stdin=subprocess.DEVNULL)

    def stop(self, timeout_s: float = 8.0) -> int:
        if self.popen.poll() is None:
            self.popen.send_signal(signal.SIGTERM)
            try:
                self.popen.wait(timeout_s)
            except subprocess.TimeoutExpired:
                self.popen.kill()
                self.popen.wait(5)
                raise AssertionError(f"compose service {self.name} ignored SIGTERM\n{self.log()[-3000:]}")
        if self._master is not None:
            try:
                os.close(self._master)
            except OSError:
                pass
        return self.popen.returncode


def client_bus(port: int, namespace: str = "robot"):
    from services.bus import Bus

    args = argparse.Namespace(mode="client", connect=[f"tcp/127.0.0.1:{port}"], listen=None, namespace=namespace,
                              zenoh_config=None, no_multicast_scouting=True, connect_wait_s=10.0)
    return Bus.open(args, "test")


def module_missing(command: str) -> str | None:
    module = COMMANDS[command][0]
    try:
        found = importlib.util.find_spec(module) is not None
    except ModuleNotFoundError:
        found = False
    return None if found else f"{module} is not written yet"


# ------------------------------------------------------------------ static checks


def test_compose_file_shape():
    compose = load_compose()
    services = compose["services"]
    assert {"router", "sim", "safety", "slam", "planner", "tui", "a1m8"} <= set(services)
    images = {spec.get("image") for spec in services.values()}
    assert images == {"lasernav:latest"}, "one image for every service"
    assert services["router"].get("build") == ".", "the router builds the image"
    assert "7447:7447/tcp" in services["router"]["ports"]
    for name, spec in services.items():
        command = service_command(spec)
        assert command[0] in COMMANDS, f"{name}: '{command[0]}' is not a lasernav command"
        if name == "secure-init":  # a one-shot of the secure profile (docs/security.md)
            assert spec["profiles"] == ["secure"] and command[:3] == ["secure", "init", "/secure"]
            continue
        if name != "tui":
            assert spec["restart"] == "unless-stopped", name
            assert healthcheck_command(spec)[:4] == ["lasernav", "status", "--check", command[0]], name
        if name != "router":
            env = service_environment(spec)
            assert env["LASERNAV_MODE"] == "client" and env["LASERNAV_CONNECT"] == "tcp/router:7447", name
            assert spec["depends_on"]["router"]["condition"] == "service_healthy", name
    for name in ("router", "sim", "safety", "slam", "planner"):
        assert not services[name].get("profiles"), f"{name} must start with a plain `docker compose up`"
    assert services["tui"]["profiles"] == ["tui"] and services["tui"]["tty"] and services["tui"]["stdin_open"]
    assert services["a1m8"]["profiles"] == ["lidar"]
    assert "devices" not in services["a1m8"], "devices: fails container creation while the lidar is unplugged"
    assert "/dev:/dev" in services["a1m8"]["volumes"] and "c 188:* rmw" in services["a1m8"]["device_cgroup_rules"]
    assert service_environment(services["sim"])["LASERNAV_YIELD_TO"] == "a1m8", "the lidar profile replaces the sim"
    assert CONTAINER_DEVICE in service_command(services["a1m8"])
    assert "./maps:/opt/lasernav/maps:ro" in services["sim"]["volumes"]
    assert service_environment(services["sim"])["LASERNAV_MAP"] == "generic"
    assert service_environment(load_compose({"LASERNAV_MAP": "maze"})["services"]["sim"])["LASERNAV_MAP"] == "maze"
    for env in ({}, {"LASERNAV_START": "1.5,1.5,0"}):  # SLAM starts where the simulator does
        both = load_compose(env)["services"]
        assert (service_environment(both["sim"])["LASERNAV_START"]
                == service_environment(both["slam"])["LASERNAV_INITIAL_POSE"] == env.get("LASERNAV_START", "2.0,2.0,0.0"))


def test_dockerfile_shape_and_install_command_matches_the_docs():
    text = DOCKERFILE.read_text()
    instructions = [line.strip() for line in re.sub(r"\\\n", " ", text).splitlines()
                    if line.strip() and not line.lstrip().startswith("#")]
    stages = [line.split() for line in instructions if line.startswith("FROM ")]
    assert all(stage[1] == "python:3.11-slim" for stage in stages), stages
    assert [stage[-1] for stage in stages] == ["pi", "full"], "a slim `pi` target, the full image last (default)"
    full = instructions[instructions.index(" ".join(stages[-1])):]
    users = [line.split()[1] for line in full if line.startswith("USER ")]
    assert users and users[-1] not in ("root", "0"), "the image must run as a non-root user"
    assert 'ENTRYPOINT ["lasernav"]' in full
    runs = [line[4:] for line in full if line.startswith("RUN ")]
    assert any(INSTALL_COMMAND in run for run in runs), f"no RUN step with `{INSTALL_COMMAND}`"
    all_runs = [line[4:] for line in instructions if line.startswith("RUN ")]
    for run in all_runs:  # every pip install in the image uses the pinned requirements only
        for part in run.split("&&"):
            if "pip install" in part:
                assert any(x in part for x in ("-r requirements.txt", "-r requirements-pi.txt", "--no-deps .")), part
    pi = instructions[:instructions.index(" ".join(stages[-1]))]
    assert not any("-r requirements.txt" in line for line in pi if line.startswith("RUN ")), \
        "the pi target installs requirements-pi.txt only"
    for line in (ROOT / "requirements.txt").read_text().splitlines():
        line = line.split("#", 1)[0].strip()
        assert not line or "==" in line, f"requirements.txt: '{line}' is not pinned"
    docs = [ROOT / "docs" / "deploy.md"] + ([ROOT / "README.md"] if (ROOT / "README.md").exists() else [])
    for doc in docs:
        body = doc.read_text()
        if doc.name == "README.md" and "pip install -r requirements.txt" not in body:
            continue  # the README does not give the install command (yet)
        assert INSTALL_COMMAND in body, f"{doc.name} must give the Dockerfile's install command `{INSTALL_COMMAND}`"
    ignored = (ROOT / ".dockerignore").read_text().split()
    assert ".venv" in ignored and ".git" in ignored and "README.md" not in ignored


def compose_cli() -> list[str] | None:
    """`docker compose` (v2 plugin), else the standalone `docker-compose`, else None."""
    docker = shutil.which("docker")
    if docker and subprocess.run([docker, "compose", "version"], capture_output=True, timeout=30).returncode == 0:
        return [docker, "compose"]
    legacy = shutil.which("docker-compose")
    if legacy and subprocess.run([legacy, "version"], capture_output=True, timeout=30).returncode == 0:
        return [legacy]
    return None


def test_compose_explore_profile_is_opt_in_and_its_variables_reach_the_service(monkeypatch):
    """`--profile explore` adds an idle `lasernav explore`; LASERNAV_EXPLORE_* become its flags."""
    from services.cli import _apply_env_and_config, build_parser

    spec = load_compose()["services"]["explore"]
    assert spec["profiles"] == ["explore"] and service_command(spec) == ["explore"]
    def parsed(compose_env: dict[str, str]):
        env = service_environment(load_compose(compose_env)["services"]["explore"])
        for name in list(os.environ):
            if name.startswith("LASERNAV_"):
                monkeypatch.delenv(name)
        for name, value in env.items():
            monkeypatch.setenv(name, value)
        parser, _module = build_parser("explore")  # the bus flags' defaults come from the environment
        args = parser.parse_args([])
        _apply_env_and_config(parser, args, [], "explore")
        return args

    idle = parsed({})
    assert idle.verb == "run" and not idle.autostart and idle.name == "" and not idle.return_to_start
    assert idle.mode == "client" and idle.connect == ["tcp/router:7447"]
    going = parsed({"LASERNAV_EXPLORE_AUTOSTART": "1", "LASERNAV_EXPLORE_NAME": "lab", "LASERNAV_EXPLORE_RETURN": "1"})
    assert going.autostart and going.name == "lab" and going.return_to_start


def test_docker_compose_config_validates():
    cli = compose_cli()
    if cli is None:
        pytest.skip("no Docker client with compose here (`docker compose version` and `docker-compose version` fail)")
    for profile_args in ([], ["--profile", "tui", "--profile", "lidar", "--profile", "explore"]):
        out = subprocess.run([*cli, "-f", str(COMPOSE_FILE), *profile_args, "config", "--quiet"],
                             capture_output=True, text=True, timeout=60, cwd=ROOT)
        assert out.returncode == 0, f"{' '.join(cli)} config: {out.stderr}"
    env = {**os.environ, "LASERNAV_MAP": "maze", "LASERNAV_START": "1.5,1.5,0"}
    out = subprocess.run([*cli, "-f", str(COMPOSE_FILE), "config"], capture_output=True, text=True, timeout=60,
                         cwd=ROOT, env=env)
    assert out.returncode == 0, out.stderr
    resolved = yaml.safe_load(out.stdout)["services"]
    assert resolved["sim"]["environment"]["LASERNAV_MAP"] == "maze"
    assert resolved["slam"]["environment"]["LASERNAV_INITIAL_POSE"] == "1.5,1.5,0"
    assert {"router", "sim", "slam", "planner"} <= set(resolved)


# ------------------------------------------------------------------ every service, for real


@pytest.fixture(scope="module")
def compose_router(tmp_path_factory):
    """The compose file's router service, run locally on an ephemeral port."""
    log_dir = tmp_path_factory.mktemp("compose")
    spec = load_compose()["services"]["router"]
    for _attempt in range(3):
        port = free_port()
        router = LocalService("router", spec, port, log_dir)
        bus = None
        try:
            bus = wait_for(lambda: router.popen.poll() is not None or _try_bus(port), 15.0, what="compose router")
        except AssertionError:
            router.stop()
            raise
        if router.popen.poll() is None:
            break
    else:
        raise AssertionError(f"compose router did not start:\n{router.log()}")
    try:
        yield port, bus, router, log_dir
    finally:
        bus.close()
        router.stop()


def _try_bus(port: int):
    try:
        return client_bus(port)
    except Exception:
        return None


def test_router_service_is_alive_and_healthy(compose_router):
    port, bus, router, _ = compose_router
    wait_for(lambda: "router" in bus.alive_services(timeout_s=1.0), 10.0, what="router liveliness")
    health = router.healthcheck()
    assert health.returncode == 0, health.stdout + health.stderr


@pytest.mark.parametrize("name", ["sim", "safety", "slam", "planner", "tui", "a1m8", "explore"])
def test_compose_service_comes_alive_on_the_bus(compose_router, name, tmp_path):
    port, bus, _router, log_dir = compose_router
    spec = load_compose()["services"][name]
    command = service_command(spec)[0]
    reason = module_missing(command)
    if reason:
        pytest.skip(f"compose service {name}: {reason}")
    device, emulator = str(tmp_path / "no-such-rplidar"), None
    if name == "a1m8" and not module_missing("a1m8-emulator"):
        # the emulated A1M8 on a pseudo-terminal stands in for the USB device mapped into the container
        device = str(tmp_path / "rplidar")
        emulator = subprocess.Popen(lasernav_argv(["a1m8-emulator", "--link", device]), stdout=subprocess.DEVNULL,
                                    stderr=subprocess.DEVNULL, stdin=subprocess.DEVNULL, env=base_env(), cwd=ROOT)
        wait_for(lambda: os.path.exists(device) or emulator.poll() is not None, 20.0, what="emulated A1M8")
    got = Collector(MESSAGE_FOR_KEY[EXTRA_CHECK[name]]) if name in EXTRA_CHECK else None
    if got is not None:
        bus.subscribe(EXTRA_CHECK[name], MESSAGE_FOR_KEY[EXTRA_CHECK[name]], got)
    service = LocalService(name, spec, port, log_dir, device=device)
    try:
        try:
            wait_for(lambda: service.popen.poll() is not None or command in bus.alive_services(timeout_s=1.0),
                     30.0, what=f"{name} liveliness")
        except AssertionError:
            raise AssertionError(f"{name} did not come alive:\n{service.log()[-3000:]}")
        assert service.popen.poll() is None, f"{name} exited with {service.popen.returncode}:\n{service.log()[-3000:]}"
        if service.health is not None:
            health = service.healthcheck()
            assert health.returncode == 0, f"{name} healthcheck failed: {health.stdout}{health.stderr}"
        if spec.get("tty"):  # an interactive app: wait until it has drawn its screen before stopping it
            wait_for(lambda: len(service.log()) > 2000 or service.popen.poll() is not None, 30.0,
                     what=f"{name} drawing on its terminal")
        if name == "sim":  # the compose start pose (LASERNAV_START) reached the simulator
            x, y, _theta = (float(v) for v in service.env["LASERNAV_START"].split(","))
            truth = got.wait(1, 20.0)[0]
            assert abs(truth.x - x) < 0.05 and abs(truth.y - y) < 0.05, truth
        if name == "a1m8" and emulator is not None:  # the driver reads the (emulated) device
            got.wait(1, 30.0, where=lambda status: status.state == "connected")
    finally:
        rc = service.stop()
        if emulator is not None:
            emulator.terminate()
            emulator.wait(10)
    assert rc == 0, f"{name} exited with {rc} on SIGTERM:\n{service.log()[-3000:]}"
    if name == "sim":  # once a service is gone, its healthcheck must fail (checked once, it costs a process)
        wait_for(lambda: command not in bus.alive_services(timeout_s=1.0), 10.0, what=f"{name} token gone")
        assert service.healthcheck().returncode != 0


def test_compose_stack_is_a_drivable_robot(compose_router, tmp_path):
    """`docker compose up` (router + sim + slam + planner), then a host client drives it like the TUI
    does (cmd_vel/teleop, through the safety layer), SLAM localises, and a goal gets the planner going."""
    from schemas import Goal, NavStatus, Pose, Truth, Twist

    port, bus, _router, log_dir = compose_router
    compose = load_compose()["services"]
    names = [n for n, spec in compose.items() if not spec.get("profiles") and n != "router"]
    missing = [n for n in names if module_missing(service_command(compose[n])[0])]
    if missing:
        pytest.skip(f"compose services not written yet: {', '.join(missing)}")
    truths, poses, statuses = Collector(Truth), Collector(Pose), Collector(NavStatus)
    bus.subscribe(keys.SIM_TRUTH, Truth, truths)
    bus.subscribe(keys.POSE, Pose, poses)
    bus.subscribe(keys.NAV_STATUS, NavStatus, statuses)
    stack = [LocalService(n, compose[n], port, log_dir) for n in names]
    try:
        wait_for(lambda: set(names) <= bus.alive_services(timeout_s=1.0)
                 or any(s.popen.poll() is not None for s in stack), 40.0, what="compose stack alive")
        for service in stack:
            assert service.popen.poll() is None, f"{service.name} exited:\n{service.log()[-3000:]}"
        start = truths.wait(1, 20.0)[0]
        poses.wait(1, 30.0)  # SLAM is localising on the simulator's scans
        x0, y0, _ = (float(v) for v in service_environment(compose["slam"])["LASERNAV_INITIAL_POSE"].split(","))
        assert abs(poses.items[0].x - x0) < 0.3 and abs(poses.items[0].y - y0) < 0.3
        # teleop from the host: forward at 0.2 m/s, as the TUI's arrow keys do
        teleop = keys.cmd_vel_source_key("teleop")
        wait_for(lambda: (bus.publish(teleop, Twist(time.time(), 0.2, 0.0, 0.0, "teleop")) or True)
                 and truths.last.x > start.x + 0.1, 20.0, interval_s=0.05, what="the simulated robot moving")
        bus.publish(teleop, Twist(time.time(), 0.0, 0.0, 0.0, "teleop"))
        goal = Goal(start.x + 1.0, start.y + 0.5)

        def planner_took_goal():
            # a teleop Twist still in flight cancels navigation ("manual override"): send again then
            bus.publish(keys.GOAL, goal)
            try:
                return statuses.wait(1, 2.0, where=lambda s: s.goal is not None and abs(s.goal["x"] - goal.x) < 1e-6
                                     and s.state in ("navigating", "reached", "blocked", "no_path"))
            except AssertionError:
                return None

        wait_for(planner_took_goal, 30.0, interval_s=0.0, what="the planner navigating to the goal")
    finally:
        codes = {s.name: s.stop() for s in reversed(stack)}
    assert all(rc == 0 for rc in codes.values()), codes


# ------------------------------------------------------------------ docker compose up, for real


def docker_unavailable() -> str | None:
    """Why the real `docker build` + `docker compose up` test cannot run here, or None."""
    docker = shutil.which("docker")
    if docker is None:
        return "no `docker` client on PATH (CI installs one with ../shared/tools/docker-offline.sh)"
    try:
        info = subprocess.run([docker, "info", "--format", "{{.ServerVersion}}"], capture_output=True, text=True,
                              timeout=30)
    except subprocess.TimeoutExpired:
        return "`docker info` timed out: no Docker daemon answering"
    if info.returncode != 0:
        return f"no Docker daemon answering (`docker info`: {info.stderr.strip().splitlines()[-1:]})"
    if compose_cli() is None:
        return "no compose (`docker compose version` and `docker-compose version` fail)"
    base = next(line.split()[1] for line in DOCKERFILE.read_text().splitlines() if line.startswith("FROM "))
    if subprocess.run([docker, "image", "inspect", base], capture_output=True, timeout=30).returncode != 0:
        return (f"base image {base} is not present and this machine reaches no image registry "
                "(../shared/tools/docker-offline.sh builds a stand-in from Debian packages)")
    return None


def _project_containers(docker: str, project: str) -> list[tuple[str, str]]:
    """(service, status) of every container of a compose project, e.g. ("sim", "Up 20 seconds (healthy)")."""
    out = subprocess.run([docker, "ps", "-a", "--filter", f"label=com.docker.compose.project={project}",
                          "--format", '{{.Label "com.docker.compose.service"}}\t{{.Status}}'],
                         capture_output=True, text=True, timeout=30)
    return [tuple(line.split("\t", 1)) for line in out.stdout.splitlines() if "\t" in line]  # type: ignore[misc]


@pytest.mark.docker
def test_docker_compose_up_builds_comes_healthy_reaches_a_goal_and_goes_down():
    """The README's Docker Compose path, for real: build the image (base image local, packages from
    PyPI only), `up -d`, every service healthy by its own healthcheck, a goal sent from the host over
    the published router port is reached, `down` removes everything."""
    from schemas import Goal, NavStatus

    reason = docker_unavailable()
    if reason:
        pytest.skip(reason)
    docker, cli = shutil.which("docker"), compose_cli()
    assert docker and cli
    build = subprocess.run([docker, "build", "--pull=false", "--target", "full", "-t", "lasernav:latest", "."],
                           capture_output=True, text=True, timeout=1500, cwd=ROOT)
    assert build.returncode == 0, f"docker build failed:\n{build.stdout[-3000:]}\n{build.stderr[-3000:]}"
    port = free_port()
    project = f"lasernavtest{os.getpid()}"
    env = {k: v for k, v in os.environ.items() if not k.startswith("LASERNAV_")}
    env["LASERNAV_ROUTER_PORT"] = str(port)
    compose = [*cli, "-f", str(COMPOSE_FILE), "-p", project]
    bus = None
    try:
        up = subprocess.run([*compose, "up", "-d"], capture_output=True, text=True, timeout=300, cwd=ROOT, env=env)
        assert up.returncode == 0, f"compose up failed:\n{up.stdout}\n{up.stderr}"
        expected = {n for n, spec in load_compose()["services"].items() if not spec.get("profiles")}

        def all_healthy():
            containers = dict(_project_containers(docker, project))
            bad = {n: s for n, s in containers.items() if "unhealthy" in s or s.startswith("Exited")}
            assert not bad, f"compose services failed: {bad}\n" + subprocess.run(
                [*compose, "logs", "--tail", "30"], capture_output=True, text=True, timeout=60, cwd=ROOT,
                env=env).stdout[-5000:]
            return set(containers) == expected and all("(healthy)" in s for s in containers.values())

        wait_for(all_healthy, 240.0, interval_s=1.0, what=f"compose services {sorted(expected)} healthy")
        bus = client_bus(port)
        statuses = Collector(NavStatus)
        bus.subscribe(keys.NAV_STATUS, NavStatus, statuses)
        x0, y0, _ = (float(v) for v in service_environment(load_compose()["services"]["sim"])["LASERNAV_START"]
                     .split(","))
        goal = Goal(x0 + 1.0, y0)

        def reached():
            bus.publish(keys.GOAL, goal)  # again while the planner has not taken it (it may still be starting)
            try:
                return statuses.wait(1, 3.0, where=lambda s: s.goal is not None and abs(s.goal["x"] - goal.x) < 1e-6
                                     and s.state in ("navigating", "reached"))
            except AssertionError:
                return None

        wait_for(reached, 60.0, interval_s=0.0, what="the compose planner taking a goal from the host")
        done = statuses.wait(1, 120.0, where=lambda s: s.goal is not None and abs(s.goal["x"] - goal.x) < 1e-6
                             and s.state in ("reached", "no_path", "blocked"))[0]
        assert done.state == "reached", done
    finally:
        if bus is not None:
            bus.close()
        down = subprocess.run([*compose, "down", "-t", "10", "--remove-orphans"], capture_output=True, text=True,
                              timeout=300, cwd=ROOT, env=env)
    assert down.returncode == 0, down.stderr
    assert _project_containers(docker, project) == [], "containers left after compose down"


@pytest.mark.docker
def test_pi_target_is_slim_runs_the_driver_and_says_what_the_rest_needs():
    """`docker build --target pi`: requirements-pi.txt only (no OpenCV/Textual), `a1m8` works, `sim`
    answers with one line saying what to install."""
    reason = docker_unavailable()
    if reason:
        pytest.skip(reason)
    docker = shutil.which("docker")
    tag = f"lasernav-pi:test{os.getpid()}"
    build = subprocess.run([docker, "build", "--pull=false", "--target", "pi", "-t", tag, "."], capture_output=True,
                           text=True, timeout=1500, cwd=ROOT)
    assert build.returncode == 0, f"docker build --target pi failed:\n{build.stdout[-3000:]}\n{build.stderr[-3000:]}"
    try:
        def run(*argv: str) -> subprocess.CompletedProcess:
            return subprocess.run([docker, "run", "--rm", "--network", "none", tag, *argv], capture_output=True,
                                  text=True, timeout=120)

        freeze = subprocess.run([docker, "run", "--rm", "--entrypoint", "pip", tag, "freeze"], capture_output=True,
                                text=True, timeout=120)
        assert freeze.returncode == 0 and "pyserial" in freeze.stdout, freeze.stderr
        assert not re.search(r"^(opencv|textual|numba)", freeze.stdout.lower(), re.M), freeze.stdout
        helped = run("a1m8", "--help")
        assert helped.returncode == 0 and "--port" in helped.stdout, helped.stderr
        for command in ("sim", "a1m8-emulator"):
            out = run(command)
            assert out.returncode == 2 and "Traceback" not in out.stderr, out.stderr
            assert "pip install opencv-python-headless==" in out.stderr, out.stderr
            assert len(out.stderr.strip().splitlines()) == 1, out.stderr
        sizes = {}
        for image in (tag, "lasernav:latest"):
            out = subprocess.run([docker, "image", "inspect", "--format", "{{.Size}}", image], capture_output=True,
                                 text=True, timeout=30)
            if out.returncode == 0:
                sizes[image] = int(out.stdout.strip())
        if "lasernav:latest" in sizes:
            assert sizes[tag] < 0.6 * sizes["lasernav:latest"], sizes
    finally:
        subprocess.run([docker, "image", "rm", "-f", tag], capture_output=True, timeout=60)


@pytest.mark.docker
def test_docker_compose_lidar_profile_starts_without_the_device_and_replaces_the_sim():
    """`docker compose --profile lidar up -d` with the lidar unplugged: the a1m8 container starts (no
    `devices:` creation failure) and waits for the port; the sim, yielding to it, publishes no scans."""
    from schemas import DeviceStatus, Scan

    reason = docker_unavailable()
    if reason:
        pytest.skip(reason)
    docker, cli = shutil.which("docker"), compose_cli()
    build = subprocess.run([docker, "build", "--pull=false", "--target", "full", "-t", "lasernav:latest", "."],
                           capture_output=True, text=True, timeout=1500, cwd=ROOT)  # this checkout's code (cached)
    assert build.returncode == 0, build.stderr[-3000:]
    port = free_port()
    project = f"lasernavlidar{os.getpid()}"
    env = {k: v for k, v in os.environ.items() if not k.startswith("LASERNAV_")}
    env.update(LASERNAV_ROUTER_PORT=str(port), LASERNAV_LIDAR_DEVICE=f"/dev/no-rplidar-{os.getpid()}")
    compose = [*cli, "-f", str(COMPOSE_FILE), "-p", project, "--profile", "lidar"]
    bus = None
    try:
        up = subprocess.run([*compose, "up", "-d"], capture_output=True, text=True, timeout=300, cwd=ROOT, env=env)
        assert up.returncode == 0, f"compose up failed (a missing device must not stop it):\n{up.stderr}"
        wait_for(lambda: dict(_project_containers(docker, project)).get("sim", "").endswith("(healthy)"), 240.0,
                 interval_s=1.0, what="sim healthy")
        status = dict(_project_containers(docker, project))["a1m8"]
        assert status.startswith("Up"), status
        bus = client_bus(port)
        states = Collector(DeviceStatus)
        bus.subscribe(keys.A1M8_STATUS, DeviceStatus, states)
        wait_for(lambda: "a1m8" in bus.alive_services(timeout_s=1.0), 60.0, what="a1m8 alive")
        assert states.wait(1, 20.0)[-1].state != "connected"
        scans = Collector(Scan)
        bus.subscribe(keys.SCAN, Scan, scans)
        heard = Collector(DeviceStatus)
        bus.subscribe(keys.A1M8_STATUS, DeviceStatus, heard)
        heard.wait(2, 20.0)  # a second or two of the bus, with the sim running and yielding
        assert not scans.items, f"{len(scans.items)} scans with the lidar profile and no lidar (sim did not yield)"
    finally:
        if bus is not None:
            bus.close()
        down = subprocess.run([*compose, "down", "-t", "10", "--remove-orphans"], capture_output=True, text=True,
                              timeout=300, cwd=ROOT, env=env)
    assert down.returncode == 0, down.stderr
    assert _project_containers(docker, project) == []
