

def test_one_gated_outlier_does_not_flag_the_filter_inconsistent():
    """A correctly rejected 50 m range must not raise INCONSISTENT (the running NIS mean is clipped)."""
    from companion.estimation.params import SupervisorParams
    from companion.estimation.state import Innovation, Reason
    from companion.estimation.supervisor import NIS_CLIP, HealthMonitor

    mon = HealthMonitor(5, SupervisorParams())
    nominal = Innovation(0.02, 0.07, 0.02**2 / 0.07 / 3.0, True, Reason.NONE)
    for k in range(300):
        mon.record_range(k * 5000, k % 5, nominal)
    outlier = Innovation(50.0, 0.07, 50.0**2 / 0.07 / 3.0, False, Reason.GATE)
    mon.record_range(300 * 5000, 0, outlier)
    assert mon.nis_mean() < 0.1
    assert mon.nis_mean() <= (199 * nominal.nu**2 / nominal.S + NIS_CLIP) / 200 + 1e-12
