"""How the motors and encoders are wired to the MCU's channels: the first-day faults.

Pure. A real base is often wired wrong: a motor's two leads reversed, an encoder's A/B
channels reversed, the two motors (or the two encoders) on each other's connectors, or an
encoder that gives no pulses at all (unpowered, a broken lead). The firmware knows nothing of
this: it drives channel 0/1 and reports channel 0/1 counts.

Order, as on the bench: a PWM channel goes to a motor connector (``swap_motors``), the motor
turns its wheel one way or the other (``invert_motor_*``, by physical wheel); a wheel's encoder
counts one way or the other (``invert_encoder_*``), or not at all (``dead_encoder_*``), and
lands on a count channel (``swap_encoders``).
"""

from __future__ import annotations

from typing import NamedTuple


class Wiring(NamedTuple):
    swap_motors: bool = False
    swap_encoders: bool = False
    invert_motor_left: bool = False
    invert_motor_right: bool = False
    invert_encoder_left: bool = False
    invert_encoder_right: bool = False
    dead_encoder_left: bool = False
    dead_encoder_right: bool = False

    @property
    def correct(self) -> bool:
        return self == Wiring()

    def wheel_pwm(self, channels: tuple[int, int]) -> tuple[int, int]:
        """The drive each physical wheel (left, right) gets from the channels' PWM."""
        left, right = (channels[1], channels[0]) if self.swap_motors else channels
        return (
            -left if self.invert_motor_left else left,
            -right if self.invert_motor_right else right,
        )

    def channel_counts(self, wheels: tuple[int, int]) -> tuple[int, int]:
        """The counts the MCU reads on its channels from the physical wheels' encoders."""
        left = 0 if self.dead_encoder_left else (-wheels[0] if self.invert_encoder_left
                                                 else wheels[0])
        right = 0 if self.dead_encoder_right else (-wheels[1] if self.invert_encoder_right
                                                   else wheels[1])
        return (right, left) if self.swap_encoders else (left, right)
