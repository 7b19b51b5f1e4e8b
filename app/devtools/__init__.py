"""Tools that measure the product: the benchmark and its CasADi + OSQP baseline, the
drag benchmark, the soak test and the protocol client they (and the tests) use."""
