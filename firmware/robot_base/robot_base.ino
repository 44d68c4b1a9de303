// robot_base: encoder counting, motor PWM and a serial link to robotd. Nothing more.
//
// Board: Arduino Uno (ATmega328P, 16 MHz). Protocol: schemas/serial-protocol.md.
// Pins (firmware/README.md, from the course's dual-motor test):
//   left motor  PWM 5 (+) / 6 (-), encoder A 2 (INT0), B 7
//   right motor PWM 10 (+) / 11 (-), encoder A 3 (INT1), B 8
// Signs (firmware/README.md): a positive MotorCommand drives that wheel forward, and its count
// increases when the wheel drives the robot forward. Wire each motor so that PWM on its "+" pin
// drives its wheel forward. The encoders are mounted mirrored, so the right one's direction is
// inverted here (RIGHT_ENCODER_SIGN); flip a sign below if your build differs (or use the
// daemon's per-side invert in config).
//
// Encoders: interrupt on CHANGE of channel A, B read for direction: 2 counts per A cycle
// ("x2" decoding), so counts per wheel revolution C = 2 x (A pulses per motor revolution) x gear
// ratio. No dynamic allocation anywhere; all state is static.

#include <Arduino.h>
#include <avr/wdt.h>
#include <util/atomic.h>

#include "protocol.h"

#define FW_MAJOR 1
#define FW_MINOR 1
#define FW_PATCH 0

#ifndef LEFT_ENCODER_SIGN
#define LEFT_ENCODER_SIGN 1
#endif
#ifndef RIGHT_ENCODER_SIGN
#define RIGHT_ENCODER_SIGN -1  // mirrored mounting
#endif

static const uint8_t PIN_LEFT_POS = 5, PIN_LEFT_NEG = 6, PIN_LEFT_A = 2, PIN_LEFT_B = 7;
static const uint8_t PIN_RIGHT_POS = 10, PIN_RIGHT_NEG = 11, PIN_RIGHT_A = 3, PIN_RIGHT_B = 8;

static const uint16_t CAPABILITIES = RB_CAP_ENCODER_QUADRATURE | RB_CAP_ENCODER_BOTH_EDGES |
                                     RB_CAP_RESET_COUNTS | RB_CAP_CONFIGURE |
                                     RB_CAP_TELEMETRY_BATCH;

// Written only by the encoder ISRs (and ResetCounts with interrupts off): volatile, and read
// atomically because an int32 is 4 separate byte loads on an 8-bit CPU.
// Unsigned: the counts wrap modulo 2^32 with defined behaviour (signed overflow is undefined);
// they go out as int32 two's complement, and the host unwraps the difference between samples.
static volatile uint32_t left_count = 0;
static volatile uint32_t right_count = 0;

static rb_decoder decoder;
static uint8_t tx_seq = 0;            // our own sequence number, one counter for every frame sent
static uint8_t last_motor_seq = 0;
static uint16_t flags = RB_FLAG_JUST_BOOTED;
static uint16_t telemetry_period_ms = RB_DEFAULT_TELEMETRY_PERIOD;
static uint16_t watchdog_ms = RB_DEFAULT_WATCHDOG;
static uint32_t last_command_ms = 0;  // millis() of the last MotorCommand (boot counts as one)
static uint32_t next_telemetry_us = 0;  // the next sample, on the absolute schedule
static int16_t pwm_left = 0, pwm_right = 0;
static rb_batcher batcher;  // batches off at boot; the held samples and when a frame is due

// Channel A changed: after the edge, A != B means one direction, A == B the other.
// Direct port reads (PIND/PINB), not digitalRead: a few cycles instead of a few microseconds.
static void left_encoder_isr() {
  const uint8_t d = PIND;
  const bool a = d & _BV(PD2), b = d & _BV(PD7);  // pins 2 and 7
  left_count += (uint32_t)((a != b) ? LEFT_ENCODER_SIGN : -LEFT_ENCODER_SIGN);
}

static void right_encoder_isr() {
  const bool a = PIND & _BV(PD3), b = PINB & _BV(PB0);  // pins 3 and 8
  right_count += (uint32_t)((a != b) ? RIGHT_ENCODER_SIGN : -RIGHT_ENCODER_SIGN);
}

static void send_frame(uint8_t type, const uint8_t *payload, uint8_t len) {
  uint8_t wire[RB_MAX_WIRE];
  const size_t n = rb_encode_frame(type, tx_seq++, payload, len, wire);
  Serial.write(wire, n);
}

// One motor: the magnitude as PWM on the pin of that direction, the other pin low.
static void drive(uint8_t pin_pos, uint8_t pin_neg, int16_t pwm) {
  if (pwm >= 0) {
    analogWrite(pin_neg, 0);
    analogWrite(pin_pos, pwm);
  } else {
    analogWrite(pin_pos, 0);
    analogWrite(pin_neg, -pwm);
  }
}

static void apply_pwm(int16_t left, int16_t right) {
  pwm_left = left;
  pwm_right = right;
  drive(PIN_LEFT_POS, PIN_LEFT_NEG, left);
  drive(PIN_RIGHT_POS, PIN_RIGHT_NEG, right);
}

static void send_hello() {
  const rb_hello hello = {RB_PROTOCOL_VERSION, FW_MAJOR,           FW_MINOR,   FW_PATCH,
                          CAPABILITIES,        telemetry_period_ms, watchdog_ms};
  uint8_t p[RB_MAX_PAYLOAD];
  send_frame(RB_HELLO, p, rb_pack_hello(&hello, p));
}

static void send_ack(const rb_frame *f) {
  const rb_ack ack = {f->type, f->seq};
  uint8_t p[RB_MAX_PAYLOAD];
  send_frame(RB_ACK, p, rb_pack_ack(&ack, p));
}

static void send_error(uint8_t type, uint8_t seq, uint8_t code) {
  const rb_error err = {type, seq, code};
  uint8_t p[RB_MAX_PAYLOAD];
  send_frame(RB_ERROR, p, rb_pack_error(&err, p));
}

static void take_sample(rb_telemetry *t) {
  ATOMIC_BLOCK(ATOMIC_RESTORESTATE) {  // counts and their timestamp from the same instant
    t->mcu_us = micros();
    t->left = (int32_t)left_count;
    t->right = (int32_t)right_count;
  }
  t->flags = flags;
  t->last_motor_seq = last_motor_seq;
  t->pwm_left = pwm_left;
  t->pwm_right = pwm_right;
}

static void send_telemetry(const rb_telemetry *t) {
  uint8_t p[RB_MAX_PAYLOAD];
  send_frame(RB_TELEMETRY, p, rb_pack_telemetry(t, p));
  flags &= (uint16_t)~RB_FLAG_RX_ERROR;  // reported once per occurrence window
}

// The held samples, if any, as one TelemetryBatch (flags as they are now).
static void send_batch(uint32_t now_us) {
  uint8_t p[RB_MAX_PAYLOAD];
  const uint8_t len = rb_batcher_pack(&batcher, flags, now_us, p);
  if (len == 0) return;
  send_frame(RB_TELEMETRY_BATCH, p, len);
  flags &= (uint16_t)~RB_FLAG_RX_ERROR;
}

// The three send rules of ConfigureBatch: a step that does not fit sends the held samples
// first; then the frame goes when this sample makes 8 held or when the frame is due.
static void hold_sample(const rb_telemetry *s, bool frame_due) {
  if (!rb_batcher_fits(&batcher, s)) send_batch(s->mcu_us);
  if (rb_batcher_hold(&batcher, s) == RB_MAX_BATCH || frame_due) send_batch(s->mcu_us);
}

static void handle_frame(const rb_frame *f, uint32_t now_ms) {
  switch (f->type) {
    case RB_HELLO_REQUEST: {
      rb_hello_request req;
      rb_unpack_hello_request(f->payload, f->len, &req);
      flags &= (uint16_t)~RB_FLAG_JUST_BOOTED;
      send_hello();
      if (req.protocol_version != RB_PROTOCOL_VERSION)
        send_error(f->type, f->seq, RB_ERR_VERSION_MISMATCH);
      break;
    }
    case RB_MOTOR_COMMAND: {
      rb_motor_command cmd;
      rb_unpack_motor_command(f->payload, f->len, &cmd);
      uint8_t clamped = 0;
      const int16_t left = rb_clamp_pwm(cmd.left, &clamped);
      const int16_t right = rb_clamp_pwm(cmd.right, &clamped);
      apply_pwm(left, right);  // at once: no ramp, no queue
#ifdef RB_TEST_HANG_RIGHT_PWM
      // A HIL build only: a hung sketch, PWM applied (the hardware watchdog's test).
      if (cmd.right == RB_TEST_HANG_RIGHT_PWM)
        for (;;) {
        }
#endif
      flags = clamped ? (flags | RB_FLAG_PWM_CLAMPED) : (flags & (uint16_t)~RB_FLAG_PWM_CLAMPED);
      flags &= (uint16_t)~RB_FLAG_WATCHDOG_TRIPPED;
      last_motor_seq = f->seq;
      last_command_ms = now_ms;
      rb_batcher_command(&batcher, micros());  // batches: the next frame F - L after it
      break;
    }
    case RB_CONFIGURE: {
      rb_configure cfg;
      rb_unpack_configure(f->payload, f->len, &cfg);
      if (rb_configure_invalid(&cfg)) {
        send_error(f->type, f->seq, RB_ERR_BAD_VALUE);
        break;
      }
      telemetry_period_ms = cfg.telemetry_period_ms;
      watchdog_ms = cfg.watchdog_ms;
      next_telemetry_us = micros() + (uint32_t)telemetry_period_ms * 1000UL;
      send_ack(f);
      break;
    }
    case RB_PING: {
      rb_ping ping;
      rb_unpack_ping(f->payload, f->len, &ping);
      uint8_t p[RB_MAX_PAYLOAD];
      send_frame(RB_PONG, p, rb_pack_ping(&ping, p));
      break;
    }
    case RB_RESET_COUNTS:
      send_batch(micros());  // samples from before the reset go out before its Ack
      ATOMIC_BLOCK(ATOMIC_RESTORESTATE) {
        left_count = 0;
        right_count = 0;
      }
      send_ack(f);
      break;
    case RB_CONFIGURE_BATCH: {
      rb_configure_batch cfg;
      rb_unpack_configure_batch(f->payload, f->len, &cfg);
      if (rb_configure_batch_invalid(&cfg)) {
        send_error(f->type, f->seq, RB_ERR_BAD_VALUE);
        break;
      }
      const uint32_t now_us = micros();
      send_batch(now_us);  // what is held goes out under the old setting, before the Ack
      rb_batcher_configure(&batcher, &cfg, now_us);
      send_ack(f);
      break;
    }
    default:  // a device->host type sent to us: not something we accept
      flags |= RB_FLAG_RX_ERROR;
      send_error(f->type, f->seq, RB_ERR_UNKNOWN_TYPE);
      break;
  }
}

static void poll_serial(uint32_t now_ms) {
  // At most what was waiting when the pass began: a reply takes as long on the wire as the
  // request it answers, so reading until the buffer is empty never ended under a stream of
  // requests, and loop() never got to the watchdog (PWM held 4x watchdog_ms in simavr).
  int budget = Serial.available();
  int c;
  while (budget-- > 0 && (c = Serial.read()) >= 0) {
    rb_frame f;
    switch (rb_decoder_feed(&decoder, (uint8_t)c, &f)) {
      case RB_FRAME: handle_frame(&f, now_ms); break;
      case RB_BAD_LENGTH:  // CRC good: type and seq can be trusted, so name the frame rejected
        flags |= RB_FLAG_RX_ERROR;
        send_error(f.type, f.seq, RB_ERR_BAD_LENGTH);
        break;
      case RB_UNKNOWN_TYPE:
        flags |= RB_FLAG_RX_ERROR;
        send_error(f.type, f.seq, RB_ERR_UNKNOWN_TYPE);
        break;
      case RB_BAD_CRC:
      case RB_BAD_COBS:
      case RB_RUNT:
      case RB_OVERSIZED: flags |= RB_FLAG_RX_ERROR; break;  // type/seq untrustworthy: no reply
      default: break;  // RB_NONE, RB_EMPTY
    }
  }
}

// The hardware watchdog: the host watchdog above is a check inside loop(), so a sketch that
// hung kept its last PWM (on a board without reset-on-open, for good). 250 ms without a
// loop() pass resets the MCU, whose setup() starts with the motors off. After a watchdog reset
// it stays enabled at its shortest period: cleared before anything else runs (.init3), or
// the board would reset again in the bootloader for ever.
void disable_watchdog_at_boot(void) __attribute__((naked, used, section(".init3")));
void disable_watchdog_at_boot(void) {
  MCUSR = 0;
  wdt_disable();
}

void setup() {
  pinMode(PIN_LEFT_POS, OUTPUT);
  pinMode(PIN_LEFT_NEG, OUTPUT);
  pinMode(PIN_RIGHT_POS, OUTPUT);
  pinMode(PIN_RIGHT_NEG, OUTPUT);
  apply_pwm(0, 0);
  pinMode(PIN_LEFT_A, INPUT_PULLUP);
  pinMode(PIN_LEFT_B, INPUT_PULLUP);
  pinMode(PIN_RIGHT_A, INPUT_PULLUP);
  pinMode(PIN_RIGHT_B, INPUT_PULLUP);
  attachInterrupt(digitalPinToInterrupt(PIN_LEFT_A), left_encoder_isr, CHANGE);
  attachInterrupt(digitalPinToInterrupt(PIN_RIGHT_A), right_encoder_isr, CHANGE);
  rb_decoder_init(&decoder);
  rb_batcher_init(&batcher);
  Serial.begin(115200);  // 8N1
  const uint8_t flush = 0;
  Serial.write(&flush, 1);  // ends whatever partial frame the host may hold
  send_hello();             // unprompted at boot
  last_command_ms = millis();
  next_telemetry_us = micros();
  wdt_enable(WDTO_250MS);
}

void loop() {
  wdt_reset();
  const uint32_t now_ms = millis();
  poll_serial(now_ms);

  if (!(flags & RB_FLAG_WATCHDOG_TRIPPED) && millis() - last_command_ms >= watchdog_ms) {
    apply_pwm(0, 0);  // host went quiet: stop, and say so until the next MotorCommand
    flags |= RB_FLAG_WATCHDOG_TRIPPED;
  }

  const uint32_t now_us = micros();
  const bool sample_due = (int32_t)(now_us - next_telemetry_us) >= 0;
  const bool frame_due = rb_batcher_due(&batcher, now_us);  // never while batches are off
  if (!sample_due && !frame_due) return;
  if (sample_due) {
    // Absolute schedule (no drift); after a stall, skip ahead rather than burst.
    next_telemetry_us += (uint32_t)telemetry_period_ms * 1000UL;
    if ((int32_t)(now_us - next_telemetry_us) >= 0)
      next_telemetry_us = now_us + (uint32_t)telemetry_period_ms * 1000UL;
  }
  // A scheduled sample, or the fresh one a due frame ends with (one sample if both).
  rb_telemetry s;
  take_sample(&s);
  if (rb_batcher_on(&batcher))
    hold_sample(&s, frame_due);
  else
    send_telemetry(&s);
}
