"""The control loop around the controller: one owner of the controller state.

- :mod:`app.runtime.cycle`           the one cycle every driver runs (headless runs,
  the live loop, replay, the drag bench, the soak): targets, obstacles, step,
  integration;
- :mod:`app.runtime.control_loop`    the loop that owns the scene and the controller,
  paced (its own thread) or stepped (``run_cycles``), and its scene switches;
- :mod:`app.runtime.loop_commands`   what the loop does with its inputs and commands;
- :mod:`app.runtime.control_process` that loop in a child process (no shared GIL);
- :mod:`app.runtime.inputs`          validation and the thread-safe latest-input slot;
- :mod:`app.runtime.pacing`          fixed-rate deadlines, rate meters, the heap freeze;
- :mod:`app.runtime.loop_stats`      the per-cycle rings and the loop's statistics;
- :mod:`app.runtime.snapshot`        the immutable state handed from control to display;
- :mod:`app.runtime.sources`         what the display reads from a loop, wherever it runs;
- :mod:`app.runtime.invariants`      the per-cycle invariant monitor;
- :mod:`app.runtime.history`         ring buffer behind the live plots;
- :mod:`app.runtime.recording`       starting a recording (a fresh scene, a new file);
- :mod:`app.runtime.session`         session files: the format, recording one;
- :mod:`app.runtime.session_reader`  reading one back;
- :mod:`app.runtime.replay`          their exact replay;
- :mod:`app.runtime.teleop`          motion scaling of a dragged target;
- :mod:`app.runtime.first_start`     the first start's kernel compile, with progress.
"""
