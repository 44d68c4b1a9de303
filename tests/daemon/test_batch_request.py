"""What robotd asks of a firmware that offers telemetry batches, from its settings."""

from __future__ import annotations

import pytest

from robotd.link_sections import SerialSettings
from robotd.protocol import ConfigureBatch, configure_batch_problem
from robotd.startup import batch_request


def test_one_frame_per_control_period_sent_25_ms_ahead() -> None:
    request = batch_request(SerialSettings(), 0.1)
    assert request == ConfigureBatch(frame_period_ms=100, lead_ms=25)
    assert configure_batch_problem(request) is None


@pytest.mark.parametrize(("serial", "period", "why"), [
    (SerialSettings(telemetry_batches=False), 0.1, "not wanted"),
    (SerialSettings(), 0.005, "a 200 Hz loop: shorter than two 20 ms samples"),
    (SerialSettings(telemetry_period_ms=60), 0.1, "not two samples per period"),
    (SerialSettings(), 2.0, "longer than the protocol's 1000 ms"),
    (SerialSettings(batch_lead_ms=50), 0.04, "a lead as long as the period"),
    # a step over 65535 us fits no batch: each sample went alone, one sampling period late
    (SerialSettings(telemetry_period_ms=70, watchdog_ms=1000), 0.2, "samples beyond a step"),
])
def test_no_batches_where_they_cannot_serve(serial: SerialSettings, period: float,
                                            why: str) -> None:
    assert batch_request(serial, period) is None, why


@pytest.mark.parametrize("lead", [0, 51, 10.5])
def test_the_lead_has_a_physical_range(lead: object) -> None:
    with pytest.raises(ValueError, match="batch_lead_ms"):
        SerialSettings(batch_lead_ms=lead)  # type: ignore[arg-type]
