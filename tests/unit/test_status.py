"""The live table of `uav-fleet up` (``FleetStatus``), fed as the launcher feeds it: record rows, decision-log lines
and the agents' summaries."""

from __future__ import annotations

from rich.console import Console

from uav_ctrl.fleet.status import FleetStatus


class Clock:
    def __init__(self):
        self.now_s = 1000.0

    def __call__(self) -> float:
        return self.now_s


def _render(status: FleetStatus) -> str:
    console = Console(width=120, record=True, file=open("/dev/null", "w"))
    console.print(status.table())
    return console.export_text()


def _row(step: int, modes=("GUIDED", "GUIDED"), late=(False, False)) -> dict:
    return {"step": step, "bits": 1e6, "energy_j": 300.0, "outage": 0.25,
            "vehicles": [{"sysid": j + 1, "x_m": 100.0 * (j + 1), "y_m": 50.0, "h_m": 215.0, "mode": modes[j],
                          "served": 10 + j, "power_w": 170.0, "target_late": late[j]} for j in range(2)]}


def _summary(sysid: int, control: str, h_m: float, **extra) -> dict:
    return {"sysid": sysid, "missed": 0, "control": control, "neighbours": 1,
            "vehicle": {"mode": "GUIDED", "armed": True, "pos_m": [10.0, 20.0, h_m], "battery_pct": 97,
                        "power_w": 250.0},
            "bus": {"rx_accepted": 40, "rx_forged": 0}, **extra}


def test_vehicles_show_from_the_take_off_with_altitude_battery_and_control():
    clock = Clock()
    status = FleetStatus(n_agents=2, target_steps=100, dt_s=1.0, sysids=[1, 2], clock=clock)
    status.set_agent_summary(0, _summary(1, "taking-off", 120.0))
    status.set_agent_summary(1, _summary(2, "holding", 210.0))
    clock.now_s += 42
    text = _render(status)
    assert "deploying: 1 of 2 vehicles" in text and "wall 0:42" in text
    assert "taking-off" in text and "holding" in text and "97%" in text
    assert "120" in text and "210" in text  # altitudes while climbing, before any record row


def test_a_vehicle_taken_from_its_agent_reads_as_lost_and_its_steps_as_missed():
    clock = Clock()
    status = FleetStatus(n_agents=2, target_steps=100, dt_s=1.0, sysids=[1, 2], clock=clock)
    for j in range(2):
        status.set_agent_summary(j, _summary(j + 1, "commanding", 210.0))
    for k in range(40):
        clock.now_s += 0.1
        brake = k >= 30
        status.add_record_rows([_row(k, modes=("GUIDED", "BRAKE" if brake else "GUIDED"), late=(k == 5, False))])
        status.add_agent_lines(0, [{"type": "decision", "sysid": 1, "world_step": k}])
        if not brake:
            status.add_agent_lines(1, [{"type": "decision", "sysid": 2, "world_step": k}])
    status.add_agent_lines(1, [{"type": "event", "event": "reboot"}])
    status.set_agent_summary(1, _summary(2, "guest", 210.0, bus={"rx_accepted": 40, "rx_forged": 3}))
    clock.now_s += 0.5
    assert status.missed(status.agents[1]) == 0  # its log may not show the last 2.5 s yet
    clock.now_s += 2.5
    assert status.missed(status.agents[0]) == 0
    assert status.missed(status.agents[1]) == 10  # steps 30..39 sent no target
    text = _render(status)
    assert "guest (reboot)" in text and "BRAKE" in text and "NOT COMMANDED: vehicle 2" in text
    assert "1 !3" in text  # one neighbour heard, three messages refused
    line = status.line()
    assert "missed 0,10" in line and "late 1,0" in line and "commanding,guest" in line
    assert "step 39/100 (39 s)" in line
    eta = status.eta_s()
    assert eta is not None and abs(eta - 61 * 0.1) < 0.05  # 10 steps per wall second, 61 to go
    assert "wall 0:07" in line
