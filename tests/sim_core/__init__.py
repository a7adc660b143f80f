"""Tests of sim_core (a package, so that this directory cannot shadow sim_core itself)."""
