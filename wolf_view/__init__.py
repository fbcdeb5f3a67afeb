"""Live 3-D view and recordings of missions and flights through Rerun (the `rerun` extra).

`wolf_view.rerun_log` is called by the runners (`wolf_sim.mission`, `hardware.flight`, the
`wolf sitl` vehicle); it reads what the planner side already exposes (`SetpointStream.map`,
`SetpointStream.last_reply` with its `PlanView`), so `wolf_planner` never imports rerun.
"""
