"""The live app: viser server, control loop, scene publisher (``serve``, the CLI's
server, is in :mod:`app.web.serving`).

Jobs, one each:

- the **control loop** (:class:`~app.runtime.control_loop.ControlLoop`) owns the
  scene and the controller and runs at the scenario's rate.  By default it runs
  in a child process (:class:`~app.runtime.control_process.ControlProcess`);
  ``control="thread"`` keeps it in this process;
- the **scene publisher** (:class:`~app.web.publisher.ScenePublisher`) draws its
  snapshots at ~30 Hz;
- viser's **event loop** thread serves HTTP and websockets; its worker threads run
  the gizmo and widget callbacks, which only store the newest input in the
  :class:`~app.runtime.inputs.InputSlot`.

Messages to the pages are queued from all of these threads, made safe by
:mod:`app.web.buffer_events`; large freed blocks go back to the system
(:mod:`app.web.allocator`); the threads run at a raised priority (:mod:`app.web.priority`).

GIL: as a thread, the control loop shares the interpreter with viser's event
loop and the publisher, and waits for the GIL whenever it wakes while one of
them holds it; with clients dragging it then falls short of 1 kHz, in a child
process it does not (measurements and the command: docs/design.md).  Hence the
process is the default.  In thread mode
:class:`LiveApp` lowers the switch interval to :data:`SWITCH_INTERVAL_S` (CPython
waits up to 5 ms by default before handing the GIL to a waiting thread).
"""

from __future__ import annotations

import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from types import TracebackType
from typing import Literal

import viser

from app.errors import HqpError
from app.resources import scenario_dir
from app.runtime import cores, first_start
from app.runtime.control_loop import ControlLoop, ControlSource, load_scene
from app.runtime.control_process import ControlProcess
from app.runtime.inputs import InputSlot, StartRecording
from app.web import allocator, meshes
from app.web.access import OperatorRoles
from app.web.buffer_events import BufferGuard, guard_buffers
from app.web.declutter import PageDeclutter
from app.web.origins import OriginPolicy, origin_checked_serve
from app.web.panel import Panel
from app.web.pip import ScopePicture
from app.web.priority import RaisedPriority, raised_priority
from app.web.publisher import DEFAULT_RATE_HZ, ScenePublisher
from app.web.scene import SceneView
from app.web.session_controls import SessionControls
from app.web.status import Status
from app.web.view import CameraDirector

SWITCH_INTERVAL_S = 0.0005
"""GIL switch interval while the app runs [s] (CPython's default is 0.005)."""
STARTING_NOTICE = "**Starting:** building the scene and the controller (a few seconds)."
"""What a page opened before the scene is ready shows in the panel."""
COMPILE_POLL_S = 0.5
"""How often the first start's compile progress is refreshed [s]."""
COMPILE_PRINT_S = 5.0
"""How often it is printed on stdout [s]."""


def scenario_files(current: Path, directory: Path | None = None) -> list[Path]:
    """Every ``*.toml`` in ``directory`` (default: the built-in scenarios; sorted) but the
    benchmark scenes (``bench_*``), plus ``current`` if it lives elsewhere or is one."""
    files = sorted(p for p in (scenario_dir() if directory is None else directory).glob("*.toml")
                   if not p.name.startswith("bench_"))
    current = current.resolve()
    if current not in [f.resolve() for f in files]:
        files.insert(0, current)
    return files


class LiveApp:
    """The live teleoperation app, startable and stoppable from code and tests.

    Args:
        scenario_path: scenario file to start with.
        host: address to bind (``127.0.0.1`` unless told otherwise).
        port: TCP port; 0 picks a free one (see :attr:`port`).
        overrides: ``--set`` overrides, applied to every scenario loaded.
        publish_hz: scene frames per second [Hz].
        control: ``"process"`` runs the control loop in a child process (no GIL
            shared with the server); ``"thread"`` runs it in this process.
        switch_interval_s: GIL switch interval while running in thread mode [s];
            ``None`` keeps the interpreter's.
        verbose: let viser print its banner and connection log.
        access_code: the code a client must enter before it may move anything
            (:mod:`app.web.access`); ``None``: no code (the loopback default).
        record_dir: record a session file into this folder from the start
            (:mod:`app.runtime.session`); the panel's Record button writes there too.
        allowed_origins: web origins accepted beside this server's own pages
            (normalised, :func:`app.web.origins.parse_allowed`).
    """

    def __init__(self, scenario_path: Path | str, host: str = "127.0.0.1", port: int = 8080,
                 overrides: Sequence[str] = (), *, publish_hz: float = DEFAULT_RATE_HZ,
                 control: Literal["process", "thread"] = "process",
                 switch_interval_s: float | None = SWITCH_INTERVAL_S,
                 verbose: bool = False, access_code: str | None = None,
                 record_dir: Path | str | None = None,
                 allowed_origins: Sequence[str] = (), pin_cpus: bool = False) -> None:
        self.scenario_path = Path(scenario_path)
        self.record_dir = None if record_dir is None else Path(record_dir).resolve()
        """Where sessions are recorded: from the start when given (``--record DIR``),
        and by the panel's Record button (default ``sessions``)."""
        self.host = host
        self.requested_port = int(port)
        self.overrides = tuple(overrides)
        self.publish_hz = publish_hz
        self.control = control
        self.pin_cpus = pin_cpus
        """With a control process: its own CPU, the server's threads off it
        (:mod:`app.runtime.cores`; ``serve`` turns it on)."""
        self.cpu_split: cores.CpuSplit | None = None
        """The CPU split in force (``None``: none)."""
        self.switch_interval_s = switch_interval_s
        self.verbose = verbose
        self.origins = OriginPolicy(host, allowed_origins)
        """Which pages may open a websocket (:mod:`app.web.origins`)."""
        self.roles = OperatorRoles([], access_code=access_code)
        """One operator per tool and the access code (:mod:`app.web.access`)."""
        self.checkpoint: Callable[[], None] = lambda: None
        """Called between the steps of :meth:`start`; may raise to abort it (``serve``
        passes its stop-signal check)."""
        self._old_switch_interval: float | None = None
        self.server: viser.ViserServer | None = None
        self._compile_job: first_start.KernelCompile | None = None
        self.slot = InputSlot()
        self.loop: ControlSource | None = None
        self.view: SceneView | None = None
        self.panel: Panel | None = None
        self.publisher: ScenePublisher | None = None
        self.sessions: SessionControls | None = None
        self.camera: CameraDirector | None = None
        self.declutter: PageDeclutter | None = None
        self.pip: ScopePicture | None = None
        self.buffers: BufferGuard | None = None
        """viser's message buffers, safe to push to from any thread
        (:mod:`app.web.buffer_events`)."""
        self.priority = ""  # what the server's threads run at (app.web.priority)

    # ----------------------------------------------------------- lifecycle
    def start(self) -> LiveApp:
        """Load the scenario, bind the port, start the control and publisher threads.

        The port is bound as soon as the scenario has loaded (a bad file binds
        nothing), so a page opened during the seconds the rest takes gets an answer
        (a "starting" notice, then the scene) rather than a refused connection.  The
        control process is launched then too and builds its own copy of the scene
        while this process loads the link meshes.  The threads started here run at
        a raised priority (:mod:`app.web.priority`).

        Raises:
            HqpError: a bad scenario file or override, or an unreadable mesh.
        """
        allocator.return_large_blocks()
        with raised_priority() as raised:
            self.priority = raised.state
            return self._start(raised)

    def _start(self, raised: RaisedPriority) -> LiveApp:
        cold = first_start.cache_is_cold()
        if not cold:
            scene = load_scene(self.scenario_path, self.overrides)  # a bad file binds nothing
            self.checkpoint()
        with origin_checked_serve(self.origins):
            server = viser.ViserServer(host=self.host, port=self.requested_port,
                                       label="HQP teleoperation", verbose=self.verbose)
        self.server = server
        self.buffers = guard_buffers(server)
        self.origins.port = int(server.get_port())
        try:
            starting = server.gui.add_markdown(STARTING_NOTICE)
            if cold:
                # A fresh install: the page answers now and shows the compile's progress
                # (the scenario file itself was checked before serve was called).
                self._compile_kernels(starting)
                scene = load_scene(self.scenario_path, self.overrides)
                self.checkpoint()
            process: ControlProcess | None = None
            if self.control == "process":
                split = cores.split() if self.pin_cpus else None
                process = ControlProcess(self.scenario_path, scene, self.slot, self.overrides,
                                         cpu=None if split is None else split.control)
                self.loop = process
                if split is not None and cores.pin_process(split.server):
                    self.cpu_split = split
                with raised.ordinary():
                    process.launch()
                self.checkpoint()
            meshes.check_meshes_available(scene.arms)
            self.checkpoint()
            if self.record_dir is not None:
                self.slot.command(StartRecording(self.record_dir))
            self.camera = CameraDirector(server)
            loop: ControlSource
            if process is not None:
                process.wait_started()
                self.checkpoint()
                loop = process
            else:
                loop = self.loop = ControlLoop(scene, self.slot, self.overrides)
            self.view = SceneView(server, self.slot, self.roles)
            self.view.on_build.append(self.camera.build)
            self.view.on_frame.append(self.camera.update)
            declutter = self.declutter = PageDeclutter(
                server, (self.view.handles, self.camera.handles),
                (self.view.labels, self.camera.labels))
            self.view.on_visibility.append(declutter.invalidate)
            self.camera.on_visibility.append(declutter.invalidate)
            pip = self.pip = ScopePicture(server, self.camera.scene_and_snapshot)
            self.panel = Panel(server, self.slot, scenario_files(self.scenario_path),
                               self.view.set_capsules_visible, self.scenario_path, self.roles,
                               self.view, self.camera)
            self.panel.pip = pip
            panel, roles, camera = self.panel, self.roles, self.camera
            server.on_client_connect(panel.add_client_controls)
            server.on_client_connect(pip.on_connect)
            server.on_client_connect(camera.on_connect)

            def _gone(client: viser.ClientHandle) -> None:
                roles.disconnect(client.client_id)
                panel.remove_client(client)
                camera.forget(client)

            server.on_client_disconnect(_gone)
            # viser registers a client (and runs the callbacks above) only after its
            # first camera message, but a raw client that never sends one can still
            # drag a target and so hold a tool.  Its websocket's own close frees it.
            server._websock_server.on_client_disconnect(
                lambda conn: roles.disconnect(conn.client_id))
            snap = loop.snapshot
            self.view.build(snap)
            self.panel.configure(snap)
            self.checkpoint()
            self.publisher = ScenePublisher(server, loop, self.view, self.panel,
                                            self.slot, self.publish_hz,
                                            per_page=[declutter.update])
            self.sessions = SessionControls(server, self.slot, self.publisher, loop,
                                            (self.record_dir or Path("sessions")).resolve(),
                                            self.roles)
            if self.control == "thread":
                if self.switch_interval_s is not None:
                    self._old_switch_interval = sys.getswitchinterval()
                    sys.setswitchinterval(self.switch_interval_s)
                loop.start()
            self.publisher.start()
            starting.remove()
        except BaseException:
            self.stop()
            raise
        return self

    def _compile_kernels(self, notice: viser.GuiMarkdownHandle) -> None:
        """Compile the kernels in children (:mod:`app.runtime.first_start`) until the
        served scene's are cached, showing the progress in ``notice`` and on stdout;
        stop signals are checked meanwhile.  The other scenes' kernels go on compiling
        in the background until done or :meth:`stop`.

        Raises:
            HqpError: the compile failed (its last line of error output).
        """
        job = self._compile_job = first_start.KernelCompile(self.scenario_path, self.overrides)
        printed = -COMPILE_PRINT_S
        while True:
            progress = job.poll()
            notice.content = f"**Starting:** {progress.text()}"
            if self.verbose and progress.elapsed_s - printed >= COMPILE_PRINT_S:
                printed = progress.elapsed_s
                print(f"{self.url} answers; {progress.text()}", flush=True)
            if progress.failed:
                job.kill()
                raise HqpError(f"compiling the kernels failed: {job.error()}")
            if progress.ready:
                break
            self.checkpoint()
            time.sleep(COMPILE_POLL_S)
        notice.content = STARTING_NOTICE

    def stop(self) -> None:
        """Stop the publisher, the control loop and the server; frees the port."""
        if self._compile_job is not None:
            self._compile_job.kill()
            self._compile_job = None
        if self.sessions is not None:
            self.sessions.close()
            self.sessions = None
        if self.publisher is not None:
            self.publisher.stop()
        if self.loop is not None:
            self.loop.stop()
        if self.server is not None:
            self.server.stop()
            self.server = None
        if self.cpu_split is not None:
            cores.restore(self.cpu_split)
            self.cpu_split = None
        if self._old_switch_interval is not None:
            sys.setswitchinterval(self._old_switch_interval)
            self._old_switch_interval = None

    def __enter__(self) -> LiveApp:
        return self.start()

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.stop()

    def control_failure(self) -> str | None:
        """Why the control loop no longer runs (its process exited, its thread
        ended), or ``None`` while it runs."""
        loop = self.loop
        if loop is None or loop.running:
            return None
        if isinstance(loop, ControlProcess):
            return f"the control process exited (code {loop.returncode})"
        return "the control thread ended"

    def kill_control(self) -> None:
        """End the control process at once (the stop watchdog's last resort)."""
        if isinstance(self.loop, ControlProcess):
            self.loop.kill()

    def tell_pages(self, text: str) -> None:
        """Show ``text`` as an error in every page's status line; the publisher stops
        first, so nothing overwrites it."""
        if self.publisher is not None:
            self.publisher.stop()
        if self.panel is not None and self.server is not None:
            with self.server.atomic():
                self.panel.update_status(Status("error", text, "stopped"))

    # ----------------------------------------------------------- queries
    @property
    def port(self) -> int:
        """The port actually bound (viser moves to the next free one if taken)."""
        if self.server is None:
            raise RuntimeError("the app is not running")
        return int(self.server.get_port())

    @property
    def url(self) -> str:
        """``http://host:port`` of the running app."""
        return f"http://{self.host}:{self.port}"

    def report(self) -> str:
        """One line with the achieved control and publisher rates."""
        assert self.loop is not None and self.publisher is not None
        st = self.loop.snapshot.stats
        pub = self.publisher.stats()
        pct = 100.0 * st.achieved_hz / st.target_hz if st.target_hz else 0.0
        return (f"control {st.achieved_hz:.1f} Hz of {st.target_hz:.0f} Hz ({pct:.1f} %), "
                f"step {st.step_ms_mean:.3f} ms mean / {st.step_ms_max:.3f} ms max, "
                f"overruns {st.overrun_pct_window:.1f} %, "
                f"wake-up late max {st.wake_late_ms_max:.2f} ms (last s) | "
                f"publisher {pub.rate_hz:.1f} Hz, {pub.frame_ms:.2f} ms/frame | "
                f"{pub.clients} client(s)")
