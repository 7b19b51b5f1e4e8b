"""Tools that measure the product: the benchmark and its CasADi + OSQP baseline, the
drag benchmark, the soak test and the protocol client they (and the tests) use.

- :mod:`app.devtools.bench`             ``bench``: the timed closed loop and its memory run;
- :mod:`app.devtools.bench_contenders`  the baselines: the captured problems solved again;
- :mod:`app.devtools.bench_result`      the bench's JSON object and its summary;
- :mod:`app.devtools.bench_env`         the process and machine it reads, C ``stdout``;
- :mod:`app.devtools.casadi_baseline`   the CasADi + OSQP and DAQP cascades;
- :mod:`app.devtools.scale_bench`       ``bench --scale``: the cycle against arms and pairs;
- :mod:`app.devtools.drag_bench`        ``bench --drags``: the live cycle under the drags;
- :mod:`app.devtools.soak`              the soak test of the live app (its parts in
  ``soak_*``: the clients' fleet, the simulated users, the landing check, the
  measurements and the report);
- :mod:`app.devtools.wire_client`       the headless client of viser's websocket protocol.
"""
