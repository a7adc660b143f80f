"""Every benchmark, each printing figures (never assertions): ``python -m auv_ppc.bench`` lists
them, one line each; :mod:`auv_ppc.bench.common` holds what they share."""
