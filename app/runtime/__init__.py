"""The control loop around the controller: one owner of the controller state.

- :mod:`app.runtime.control_loop`    the loop that owns the scene and the controller,
  paced (its own thread) or stepped (``run_cycles``);
- :mod:`app.runtime.control_process` that loop in a child process (no shared GIL);
- :mod:`app.runtime.inputs`          validation and the thread-safe latest-input slot;
- :mod:`app.runtime.pacing`          fixed-rate deadlines, rate meters, the heap freeze;
- :mod:`app.runtime.snapshot`        the immutable state handed from control to display;
- :mod:`app.runtime.invariants`      the per-cycle invariant monitor;
- :mod:`app.runtime.history`         ring buffer behind the live plots;
- :mod:`app.runtime.session`         session files (record);
- :mod:`app.runtime.replay`          their exact replay;
- :mod:`app.runtime.teleop`          motion scaling of a dragged target.
"""
