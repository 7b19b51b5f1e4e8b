"""The controller: its configuration records (:mod:`app.control.settings`), one cycle's
kinematic state of every arm (:mod:`app.control.configuration`), the levels
(:mod:`app.control.hierarchy`), the default hierarchy
(:mod:`app.control.default_hierarchy`), the compiled rows
(:mod:`app.control.assembly`) and the control cycle (:mod:`app.control.controller`)."""
