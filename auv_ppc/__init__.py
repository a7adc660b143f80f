"""The composition root: the ``auv-ppc`` command and the app assembly.

The layers import one way, ``sim_core`` <- ``server`` <- ``web`` <- ``auv_ppc``: this
package is the only one that knows all three, and mounts the dashboard on the service.
Benchmarks and the reproduction report live here too, outside the pure core.
"""
