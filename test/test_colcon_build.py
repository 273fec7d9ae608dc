"""The package builds with colcon in a ROS 2 workspace, and the built entry point runs the node.

A throwaway workspace gets a copy of the package's files in `src/tyre_node`; `colcon build`
(colcon-core + colcon-ros, the `ament_python` build type) must produce the install tree that
`ros2 run tyre_node tyre_node` relies on. Then `install/tyre_node/lib/tyre_node/tyre_node` is
started with the workspace's own environment (colcon's generated `install/setup.sh`), the node
must appear in the ROS graph, answer a wheel state with a finite fused force, and exit 0 on
SIGINT. A `sitecustomize` probe in the child reports which `tyre_node` it imported, so the test
proves the node ran from the install tree, not from this source checkout.

Plain `colcon build`, not `--symlink-install`: the pinned colcon-core (0.19.0) with setuptools 80
cannot do symlink installs (setuptools 80 dropped `setup.py develop --editable`).
"""
from __future__ import annotations

import math
import os

os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"  # DDS must never leave loopback

import shlex
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

pytest.importorskip("colcon_core", reason="colcon-core is not installed (pip install -r requirements.txt)")
pytest.importorskip("colcon_ros", reason="colcon-ros is not installed (pip install -r requirements.txt)")

REPO = Path(__file__).resolve().parent.parent
PACKAGE = "tyre_node"
PACKAGE_FILES = ("package.xml", "setup.py", "setup.cfg")
PACKAGE_DIRS = ("resource", "tyre_node", "config", "msg_defs")
NAMESPACE = "/colcon_test"
BUILD_TIMEOUT_S = 120.0
NODE_UP_TIMEOUT_S = 30.0
# The node's name is in the graph before its publishers: in between it builds its models, and on
# the first start of a fresh install that compiles the numba MF kernel (its cache is empty), which
# took 18 s on the loaded 2-core CI machine.
NODE_READY_TIMEOUT_S = 60.0
PROBE_TAG = "COLCON_TEST_PROBE"

# Runs in the child at interpreter start (sitecustomize) and reports at exit what it imported.
PROBE_SOURCE = f'''\
import atexit, sys

def _report():
    mod = sys.modules.get("tyre_node")
    print("{PROBE_TAG} tyre_node=" + str(getattr(mod, "__file__", None)), file=sys.stderr)
    res = sys.modules.get("tyre_node.resources")
    if res is not None:
        print("{PROBE_TAG} share=" + str(res.package_share()), file=sys.stderr)
    sys.stderr.flush()

atexit.register(_report)
'''


def copy_package(dest: Path) -> None:
    """The files a checkout ships (no caches, no build output) into dest."""
    dest.mkdir(parents=True)
    for name in PACKAGE_FILES:
        shutil.copy2(REPO / name, dest / name)
    ignore = shutil.ignore_patterns("__pycache__", "*.pyc", "*.egg-info")
    for name in PACKAGE_DIRS:
        shutil.copytree(REPO / name, dest / name, ignore=ignore)


def relative_files(root: Path) -> set[str]:
    return {str(p.relative_to(root)) for p in root.rglob("*")
            if p.is_file() and "__pycache__" not in p.parts}


@pytest.fixture(scope="module")
def workspace(tmp_path_factory) -> Path:
    ws = tmp_path_factory.mktemp("colcon_ws")
    copy_package(ws / "src" / PACKAGE)
    env = dict(os.environ, COLCON_HOME=str(ws / ".colcon_home"))
    env.pop("PYTHONPATH", None)
    cmd = [sys.executable, "-m", "colcon", "build", "--base-paths", "src",
           "--event-handlers", "console_direct-"]
    done = subprocess.run(cmd, cwd=ws, env=env, capture_output=True, text=True,
                          timeout=BUILD_TIMEOUT_S)
    assert done.returncode == 0, f"colcon build failed ({done.returncode}):\n{done.stdout}\n{done.stderr}"
    assert "Finished <<< tyre_node" in done.stdout, done.stdout
    return ws


def install_prefix(ws: Path) -> Path:
    return ws / "install" / PACKAGE


def site_packages(ws: Path) -> Path:
    py = f"python{sys.version_info.major}.{sys.version_info.minor}"
    return install_prefix(ws) / "lib" / py / "site-packages"


def test_install_tree_has_what_ros2_run_needs(workspace: Path) -> None:
    prefix = install_prefix(workspace)
    share = prefix / "share" / PACKAGE
    assert (share / "package.xml").read_bytes() == (REPO / "package.xml").read_bytes()
    assert (prefix / "share" / "ament_index" / "resource_index" / "packages" / PACKAGE).is_file()
    # colcon-ros's ament_python task (not the generic python one) adds the AMENT_PREFIX_PATH hook
    assert "ament_prefix_path" in (share / "package.dsv").read_text()
    for folder in ("config", "msg_defs"):
        expected = relative_files(REPO / folder)
        assert expected, f"{folder}/ is empty in the source tree"
        assert relative_files(share / folder) == expected, f"share/{PACKAGE}/{folder} differs from {folder}/"
    tir = Path("config") / "tyres" / "PacejkaBook_Defaults.tir"
    assert (share / tir).read_bytes() == (REPO / tir).read_bytes()
    entry = prefix / "lib" / PACKAGE / PACKAGE
    assert entry.is_file() and os.access(entry, os.X_OK), f"{entry} missing or not executable"
    assert entry.read_text().splitlines()[0] == f"#!{sys.executable}"
    assert (prefix / "lib" / PACKAGE / "tyre").is_file()
    assert (site_packages(workspace) / PACKAGE / "__init__.py").is_file()
    assert (site_packages(workspace) / PACKAGE / "ros" / "node.py").is_file()


def test_ament_index_finds_the_installed_share(workspace: Path) -> None:
    """What `ros2 run` / `get_package_share_directory` see once the workspace is sourced."""
    code = ("from ament_index_python.packages import get_package_share_directory, get_package_prefix;"
            "print(get_package_prefix('tyre_node')); print(get_package_share_directory('tyre_node'))")
    out = run_in_workspace(workspace, f"{shlex.quote(sys.executable)} -c {shlex.quote(code)}",
                           capture=True)
    prefix, share = out.stdout.split()
    assert Path(prefix) == install_prefix(workspace)
    assert Path(share) == install_prefix(workspace) / "share" / PACKAGE


def workspace_env(ws: Path, probe_dir: Path | None = None) -> dict[str, str]:
    """This process's environment without its own PYTHONPATH, AMENT_PREFIX_PATH = the venv
    (where the rclpy wheels put their share/), and the probe appended to PYTHONPATH; the
    workspace's own paths come from sourcing install/setup.sh (see run_in_workspace)."""
    env = dict(os.environ)
    env["AMENT_PREFIX_PATH"] = sys.prefix
    env.pop("PYTHONPATH", None)
    env.pop("COLCON_PREFIX_PATH", None)
    env["PYTHONUNBUFFERED"] = "1"
    env["COLCON_TEST_PROBE_DIR"] = str(probe_dir) if probe_dir else ""
    return env


def source_then(command: str) -> str:
    """A bash line that sources the workspace as a user does, then execs `command`."""
    return ('. install/setup.sh && '
            'if [ -n "$COLCON_TEST_PROBE_DIR" ]; then export PYTHONPATH="$PYTHONPATH:$COLCON_TEST_PROBE_DIR"; fi && '
            f'exec {command}')


def run_in_workspace(ws: Path, command: str, capture: bool = False) -> subprocess.CompletedProcess:
    done = subprocess.run(["bash", "-c", source_then(command)], cwd=ws, env=workspace_env(ws),
                          capture_output=True, text=True, timeout=60)
    assert done.returncode == 0, f"{command} failed ({done.returncode}):\n{done.stdout}\n{done.stderr}"
    return done


class GraphClient:
    """An rclpy node in this process (own context) that looks at the ROS graph and talks to the node."""

    def __init__(self) -> None:
        import rclpy
        from geometry_msgs.msg import WrenchStamped
        from rclpy.context import Context
        from rclpy.executors import SingleThreadedExecutor
        from sensor_msgs.msg import JointState

        self.context = Context()
        rclpy.init(context=self.context)
        self.node = rclpy.create_node(f"colcon_test_client_{os.getpid()}", context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.fused: list = []
        self.state_pub = self.node.create_publisher(JointState, f"{NAMESPACE}/wheels/fl/state", 10)
        self.node.create_subscription(WrenchStamped, f"{NAMESPACE}/wheels/fl/force/fused",
                                      self.fused.append, 10)

    def spin_for(self, seconds: float) -> None:
        self.executor.spin_once(timeout_sec=seconds)

    def node_is_up(self) -> bool:
        return (PACKAGE, NAMESPACE) in self.node.get_node_names_and_namespaces()

    def fused_publishers(self) -> list[str]:
        infos = self.node.get_publishers_info_by_topic(f"{NAMESPACE}/wheels/fl/force/fused")
        return [f"{i.node_namespace}/{i.node_name}:{i.topic_type}" for i in infos]

    def publish_state(self, sec: int) -> None:
        from sensor_msgs.msg import JointState
        msg = JointState()
        msg.header.stamp.sec = sec
        msg.name = ["slip_ratio", "slip_angle", "vertical_load"]
        msg.position = [0.05, 0.03, 4000.0]
        self.state_pub.publish(msg)

    def close(self) -> None:
        self.executor.shutdown()
        self.node.destroy_node()
        self.context.try_shutdown()


def wait_for(predicate, timeout: float, proc: subprocess.Popen, client: GraphClient, what: str) -> None:
    deadline = time.monotonic() + timeout
    while not predicate():
        if proc.poll() is not None:
            raise AssertionError(f"the built node exited ({proc.returncode}) while waiting for {what}")
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout} s waiting for {what}")
        client.spin_for(0.05)


def probe_lines(stderr: str) -> dict[str, str]:
    found = {}
    for line in stderr.splitlines():
        if line.startswith(PROBE_TAG + " "):
            key, _, value = line[len(PROBE_TAG) + 1:].partition("=")
            found[key] = value
    return found


def test_built_entry_point_starts_the_node_and_stops_on_sigint(workspace: Path, tmp_path: Path) -> None:
    probe_dir = tmp_path / "probe"
    probe_dir.mkdir()
    (probe_dir / "sitecustomize.py").write_text(PROBE_SOURCE)
    entry = f"install/{PACKAGE}/lib/{PACKAGE}/{PACKAGE} --ros-args -r __ns:={NAMESPACE}"
    stderr_path = tmp_path / "node.stderr"
    with open(stderr_path, "w") as stderr_file:
        # bash execs the entry point, so the pid is the node's and SIGINT reaches it directly
        proc = subprocess.Popen(["bash", "-c", source_then(entry)], cwd=workspace,
                                env=workspace_env(workspace, probe_dir), stdout=stderr_file,
                                stderr=subprocess.STDOUT, start_new_session=True)
        client = GraphClient()
        try:
            wait_for(client.node_is_up, NODE_UP_TIMEOUT_S, proc, client,
                     f"node {NAMESPACE}/{PACKAGE} in the ROS graph")
            # the node's name in publisher info can lag its topic by a discovery round: poll
            fused_by_node = f"{NAMESPACE}/{PACKAGE}:geometry_msgs/msg/WrenchStamped"
            wait_for(lambda: fused_by_node in client.fused_publishers(), NODE_READY_TIMEOUT_S, proc, client,
                     f"the fused publisher ({fused_by_node})")
            # the installed node loaded its .tir from the install share: it computes forces
            wait_for(lambda: client.state_pub.get_subscription_count() > 0, 10.0, proc, client,
                     "the node to subscribe to wheels/fl/state")
            sec = 1
            deadline = time.monotonic() + 10.0
            while not client.fused and time.monotonic() < deadline and proc.poll() is None:
                client.publish_state(sec)
                sec += 1
                client.spin_for(0.2)
            assert client.fused, "no fused force came back for a valid wheel state"
            force = client.fused[0].wrench.force
            assert all(math.isfinite(v) for v in (force.x, force.y, force.z))
            assert force.z == pytest.approx(4000.0, rel=1e-6)
            assert 100.0 < force.x < 10_000.0, f"Fx {force.x} N for kappa 0.05 at Fz 4 kN"
            assert client.fused[0].header.stamp.sec >= 1
        finally:
            client.close()
            if proc.poll() is None:
                proc.send_signal(signal.SIGINT)
            try:
                returncode = proc.wait(timeout=15)
            except subprocess.TimeoutExpired:
                os.killpg(proc.pid, signal.SIGKILL)
                proc.wait(timeout=5)
                returncode = None
    log = stderr_path.read_text(errors="replace")
    assert returncode == 0, f"the node exited {returncode} after SIGINT:\n{log}"
    probe = probe_lines(log)
    assert "tyre_node" in probe, f"the probe did not report (sitecustomize not loaded?):\n{log}"
    imported = Path(probe["tyre_node"]).resolve()
    assert imported.is_relative_to(site_packages(workspace).resolve()), \
        f"the child imported tyre_node from {imported}, not from the colcon install tree"
    assert Path(probe["share"]).resolve() == (install_prefix(workspace) / "share" / PACKAGE).resolve()
