"""The signal names of ``controller_state`` (no ROS import): written once, read by the node,
the offline bag writer, the recorder's live view and the readers.

Each message's ``name`` is SIGNALS followed by ``P_hat_0 .. P_hat_{N-1}``; docs/bags.md gives
every signal's unit and meaning.
"""

from __future__ import annotations

#: why a measurement is rejected, in controller_state's order (rejected_<kind>)
MEASUREMENT_KINDS = ("nonfinite", "joint", "layout", "backwards", "ahead", "foreign", "lone", "law")
#: why a reference window is rejected, in controller_state's order (rejected_<kind>)
WINDOW_KINDS = ("window_malformed", "window_joint", "window_bounds", "window_foreign")
#: the measurement kinds of the first counters (the others follow output_enabled)
REJECTION_KINDS = ("nonfinite", "joint", "layout", "backwards")
#: the law's signals, between phi_ref and f_hat
LAW_SIGNALS = ("phi_ref", "phi_dot_ref", "phi_ddot_ref", "error", "error_rate", "s", "p_hat",
               "gain", "u_hat", "u", "delta_l_raw", "delta_l", "f_hat")
SIGNALS = (*LAW_SIGNALS, "rejected_measurements",
           *(f"rejected_{kind}" for kind in REJECTION_KINDS), "stale", "watchdog_trips",
           "output_enabled",
           *(f"rejected_{kind}" for kind in MEASUREMENT_KINDS if kind not in REJECTION_KINDS),
           "rejected_windows", *(f"rejected_{kind}" for kind in WINDOW_KINDS),
           "uncovered_measurements", "window_fallbacks")
#: the counters: an offline run (no ROS input) has every one at 0
COUNTERS = tuple(name for name in SIGNALS
                 if name.startswith("rejected_") or name in ("uncovered_measurements",
                                                             "window_fallbacks", "watchdog_trips"))
