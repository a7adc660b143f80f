"""Benchmarks that print figures (never assertions): ``python -m auv_ppc.bench.sim``,
``auv_ppc.bench.service`` and ``auv_ppc.bench.web``."""
