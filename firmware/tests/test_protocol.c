/* Host test of firmware/robot_base/protocol.c against the shared vectors (vectors.h is generated
 * by schemas/gen_vectors.py from the same data as schemas/serial-vectors.json). */
#include <stdio.h>
#include <string.h>

#include "../robot_base/protocol.h"
#include "vectors.h"

static int failures = 0;
static int checks = 0;

#define CHECK(cond, ...)                                 \
  do {                                                   \
    checks++;                                            \
    if (!(cond)) {                                       \
      failures++;                                        \
      printf("FAIL %s:%d: ", __FILE__, __LINE__);        \
      printf(__VA_ARGS__);                               \
      printf("\n");                                      \
    }                                                    \
  } while (0)

/* Payload -> field values in layout order (a batch's head, its steps in st[][3], their number
 * in *nst); returns the number of fields or -1. */
static int fields_of(uint8_t type, const uint8_t *p, uint8_t len, int64_t *f, int64_t st[][3],
                     int *nst) {
  *nst = 0;
  switch (type) {
    case RB_HELLO_REQUEST: {
      rb_hello_request m;
      if (rb_unpack_hello_request(p, len, &m)) return -1;
      f[0] = m.protocol_version;
      return 1;
    }
    case RB_HELLO: {
      rb_hello m;
      if (rb_unpack_hello(p, len, &m)) return -1;
      f[0] = m.protocol_version; f[1] = m.fw_major; f[2] = m.fw_minor; f[3] = m.fw_patch;
      f[4] = m.capabilities; f[5] = m.telemetry_period_ms; f[6] = m.watchdog_ms;
      return 7;
    }
    case RB_MOTOR_COMMAND: {
      rb_motor_command m;
      if (rb_unpack_motor_command(p, len, &m)) return -1;
      f[0] = m.left; f[1] = m.right;
      return 2;
    }
    case RB_CONFIGURE: {
      rb_configure m;
      if (rb_unpack_configure(p, len, &m)) return -1;
      f[0] = m.telemetry_period_ms; f[1] = m.watchdog_ms;
      return 2;
    }
    case RB_PING:
    case RB_PONG: {
      rb_ping m;
      if (rb_unpack_ping(p, len, &m)) return -1;
      f[0] = m.token;
      return 1;
    }
    case RB_RESET_COUNTS: return len == 0 ? 0 : -1;
    case RB_ACK: {
      rb_ack m;
      if (rb_unpack_ack(p, len, &m)) return -1;
      f[0] = m.acked_type; f[1] = m.acked_seq;
      return 2;
    }
    case RB_TELEMETRY: {
      rb_telemetry m;
      if (rb_unpack_telemetry(p, len, &m)) return -1;
      f[0] = m.mcu_us; f[1] = m.left; f[2] = m.right; f[3] = m.flags;
      f[4] = m.last_motor_seq; f[5] = m.pwm_left; f[6] = m.pwm_right;
      return 7;
    }
    case RB_ERROR: {
      rb_error m;
      if (rb_unpack_error(p, len, &m)) return -1;
      f[0] = m.rejected_type; f[1] = m.rejected_seq; f[2] = m.code;
      return 3;
    }
    case RB_CONFIGURE_BATCH: {
      rb_configure_batch m;
      if (rb_unpack_configure_batch(p, len, &m)) return -1;
      f[0] = m.frame_period_ms; f[1] = m.lead_ms;
      return 2;
    }
    case RB_TELEMETRY_BATCH: {
      rb_telemetry_batch m;
      if (rb_unpack_telemetry_batch(p, len, &m)) return -1;
      f[0] = m.newest.mcu_us; f[1] = m.newest.left; f[2] = m.newest.right;
      f[3] = m.newest.flags; f[4] = m.newest.last_motor_seq; f[5] = m.newest.pwm_left;
      f[6] = m.newest.pwm_right;
      *nst = m.count - 1;
      for (int k = 0; k < *nst; k++) {
        st[k][0] = m.steps[k].dt_us; st[k][1] = m.steps[k].d_left; st[k][2] = m.steps[k].d_right;
      }
      return 7;
    }
    default: return -1;
  }
}

static rb_telemetry telemetry_of(const int64_t *f) {
  rb_telemetry m = {(uint32_t)f[0], (int32_t)f[1], (int32_t)f[2], (uint16_t)f[3],
                    (uint8_t)f[4], (int16_t)f[5], (int16_t)f[6]};
  return m;
}

/* A decoded frame equals the vector's: type, seq, fields and (for a batch) steps. */
static void check_frame(const char *name, const rb_frame *fr, const vec_frame *want) {
  int64_t f[7], st[RB_MAX_BATCH - 1][3];
  int nst;
  int nf = fields_of(fr->type, fr->payload, fr->len, f, st, &nst);
  CHECK(fr->type == want->type && fr->seq == want->seq, "%s: type/seq", name);
  CHECK(nf == want->nfields, "%s: %d fields", name, nf);
  for (int k = 0; k < nf && k < want->nfields; k++)
    CHECK(f[k] == want->fields[k], "%s: field %d %lld != %lld", name, k, (long long)f[k],
          (long long)want->fields[k]);
  CHECK(nst == want->nsteps, "%s: %d steps != %d", name, nst, want->nsteps);
  for (int k = 0; k < nst && k < want->nsteps; k++)
    for (int j = 0; j < 3; j++)
      CHECK(st[k][j] == want->steps[k][j], "%s: step %d.%d", name, k, j);
}

/* Field values -> payload with the firmware's pack functions. */
static uint8_t pack_of(const vec_frame *v, uint8_t *p) {
  const int64_t *f = v->fields;
  switch (v->type) {
    case RB_HELLO_REQUEST: {
      rb_hello_request m = {(uint8_t)f[0]};
      return rb_pack_hello_request(&m, p);
    }
    case RB_HELLO: {
      rb_hello m = {(uint8_t)f[0], (uint8_t)f[1], (uint8_t)f[2], (uint8_t)f[3],
                    (uint16_t)f[4], (uint16_t)f[5], (uint16_t)f[6]};
      return rb_pack_hello(&m, p);
    }
    case RB_MOTOR_COMMAND: {
      rb_motor_command m = {(int16_t)f[0], (int16_t)f[1]};
      return rb_pack_motor_command(&m, p);
    }
    case RB_CONFIGURE: {
      rb_configure m = {(uint16_t)f[0], (uint16_t)f[1]};
      return rb_pack_configure(&m, p);
    }
    case RB_PING:
    case RB_PONG: {
      rb_ping m = {(uint32_t)f[0]};
      return rb_pack_ping(&m, p);
    }
    case RB_RESET_COUNTS: return 0;
    case RB_ACK: {
      rb_ack m = {(uint8_t)f[0], (uint8_t)f[1]};
      return rb_pack_ack(&m, p);
    }
    case RB_TELEMETRY: {
      rb_telemetry m = telemetry_of(f);
      return rb_pack_telemetry(&m, p);
    }
    case RB_ERROR: {
      rb_error m = {(uint8_t)f[0], (uint8_t)f[1], (uint8_t)f[2]};
      return rb_pack_error(&m, p);
    }
    case RB_CONFIGURE_BATCH: {
      rb_configure_batch m = {(uint16_t)f[0], (uint16_t)f[1]};
      return rb_pack_configure_batch(&m, p);
    }
    case RB_TELEMETRY_BATCH: {
      rb_telemetry_batch m;
      m.newest = telemetry_of(f);
      m.count = (uint8_t)(v->nsteps + 1);
      for (int k = 0; k < v->nsteps; k++) {
        m.steps[k].dt_us = (uint16_t)v->steps[k][0];
        m.steps[k].d_left = (int16_t)v->steps[k][1];
        m.steps[k].d_right = (int16_t)v->steps[k][2];
      }
      return rb_pack_telemetry_batch(&m, p);
    }
    default: return 0xFF;
  }
}

static void test_encode_vectors(void) {
  for (int i = 0; i < N_ENCODE_VECTORS; i++) {
    const vec_encode *v = &ENCODE_VECTORS[i];
    uint8_t payload[RB_MAX_PAYLOAD], wire[RB_MAX_WIRE];
    uint8_t len = pack_of(&v->msg, payload);
    CHECK(len == v->payload_len, "%s: payload %u != %u", v->name, len, v->payload_len);
    CHECK(rb_payload_size(v->msg.type, payload, len) == len, "%s: rb_payload_size", v->name);
    size_t n = rb_encode_frame(v->msg.type, v->msg.seq, payload, len, wire);
    CHECK(n == v->wire_len && memcmp(wire, v->wire, n) == 0, "%s: wire bytes differ", v->name);

    rb_decoder d;
    rb_frame fr;
    rb_result last = RB_NONE;
    rb_decoder_init(&d);
    for (uint16_t k = 0; k < v->wire_len; k++) last = rb_decoder_feed(&d, v->wire[k], &fr);
    CHECK(last == RB_FRAME, "%s: decode result %d", v->name, (int)last);
    if (last == RB_FRAME) check_frame(v->name, &fr, &v->msg);
  }
}

static void test_decode_vectors(void) {
  for (int i = 0; i < N_DECODE_VECTORS; i++) {
    const vec_decode *v = &DECODE_VECTORS[i];
    rb_decoder d;
    rb_frame fr;
    int got = 0;
    rb_decoder_init(&d);
    for (uint16_t k = 0; k < v->input_len; k++) {
      if (rb_decoder_feed(&d, v->input[k], &fr) != RB_FRAME) continue;
      if (got < v->nframes) check_frame(v->name, &fr, &v->frames[got]);
      got++;
    }
    CHECK(got == v->nframes, "%s: %d frames, expected %d", v->name, got, v->nframes);
    const uint32_t s[8] = {d.stats.frames, d.stats.bytes, d.stats.bad_crc, d.stats.bad_cobs,
                           d.stats.bad_length, d.stats.unknown_type, d.stats.oversized,
                           d.stats.empty};
    for (int k = 0; k < 8; k++)
      CHECK(s[k] == v->stats[k], "%s: stat %d = %lu, expected %lu", v->name, k,
            (unsigned long)s[k], (unsigned long)v->stats[k]);
  }
}

static void test_misc(void) {
  const uint8_t check[] = "123456789";
  CHECK(rb_crc16(check, 9) == 0x29B1, "crc check value");
  uint8_t c = 0;
  CHECK(rb_clamp_pwm(255, &c) == 255 && c == 0, "clamp 255");
  CHECK(rb_clamp_pwm(-255, &c) == -255 && c == 0, "clamp -255");
  CHECK(rb_clamp_pwm(256, &c) == 255 && c == 1, "clamp 256");
  c = 0;
  CHECK(rb_clamp_pwm(-32768, &c) == -255 && c == 1, "clamp int16 min");
  rb_configure cfg = {20, 300};
  CHECK(!rb_configure_invalid(&cfg), "configure defaults valid");
  cfg.telemetry_period_ms = 4;
  CHECK(rb_configure_invalid(&cfg), "period 4 invalid");
  cfg.telemetry_period_ms = 1000;
  cfg.watchdog_ms = 5001;
  CHECK(rb_configure_invalid(&cfg), "watchdog 5001 invalid");
  cfg.watchdog_ms = 50;
  CHECK(!rb_configure_invalid(&cfg), "range ends valid");
  uint8_t big[RB_MAX_PAYLOAD + 1] = {0}, wire[RB_MAX_WIRE];
  CHECK(rb_encode_frame(0x60, 0, big, RB_MAX_PAYLOAD + 1, wire) == 0, "oversized encode refused");
  CHECK(rb_encode_frame(0x60, 0, big, RB_MAX_PAYLOAD, wire) <= RB_MAX_WIRE, "max frame fits");
  /* A long run of non-zero bytes is counted once, then a good frame after 0x00 decodes. */
  rb_decoder d;
  rb_frame fr;
  rb_decoder_init(&d);
  for (int k = 0; k < 1000; k++) rb_decoder_feed(&d, 0x01, &fr);
  rb_decoder_feed(&d, 0x00, &fr);
  uint8_t p[1] = {RB_PROTOCOL_VERSION};
  size_t n = rb_encode_frame(RB_HELLO_REQUEST, 9, p, 1, wire);
  rb_result r = RB_NONE;
  for (size_t k = 0; k < n; k++) r = rb_decoder_feed(&d, wire[k], &fr);
  CHECK(d.stats.oversized == 1 && r == RB_FRAME && fr.seq == 9, "oversized then resync");
  /* Known-type wrong length and unknown type report the rejected type and seq. */
  n = rb_encode_frame(RB_MOTOR_COMMAND, 77, p, 1, wire);
  for (size_t k = 0; k < n; k++) r = rb_decoder_feed(&d, wire[k], &fr);
  CHECK(r == RB_BAD_LENGTH && fr.type == RB_MOTOR_COMMAND && fr.seq == 77, "bad length info");
  n = rb_encode_frame(0x42, 78, p, 1, wire);
  for (size_t k = 0; k < n; k++) r = rb_decoder_feed(&d, wire[k], &fr);
  CHECK(r == RB_UNKNOWN_TYPE && fr.type == 0x42 && fr.seq == 78, "unknown type info");
}

/* The batch builder reproduces every TelemetryBatch vector from its samples. */
static void test_batcher_vectors(void) {
  int batches = 0;
  for (int i = 0; i < N_ENCODE_VECTORS; i++) {
    const vec_encode *v = &ENCODE_VECTORS[i];
    if (v->msg.type != RB_TELEMETRY_BATCH) continue;
    batches++;
    rb_batcher b;
    rb_batcher_init(&b);
    const rb_configure_batch on = {100, 10};
    rb_batcher_configure(&b, &on, 0);
    rb_telemetry s = telemetry_of(v->msg.fields); /* the status at the newest sample */
    for (int k = 0; k < v->nsamples; k++) {
      s.mcu_us = (uint32_t)v->samples[k][0];
      s.left = (int32_t)v->samples[k][1];
      s.right = (int32_t)v->samples[k][2];
      CHECK(rb_batcher_fits(&b, &s), "%s: sample %d fits", v->name, k);
      CHECK(rb_batcher_hold(&b, &s) == k + 1, "%s: %d held", v->name, k + 1);
    }
    uint8_t payload[RB_MAX_PAYLOAD], wire[RB_MAX_WIRE];
    const uint8_t len = rb_batcher_pack(&b, (uint16_t)v->msg.fields[3], 5000, payload);
    CHECK(len == v->payload_len, "%s: batch payload %u != %u", v->name, len, v->payload_len);
    const size_t n = rb_encode_frame(RB_TELEMETRY_BATCH, v->msg.seq, payload, len, wire);
    CHECK(n == v->wire_len && memcmp(wire, v->wire, n) == 0, "%s: batch wire differs", v->name);
    CHECK(b.n == 0 && b.last_frame_us == 5000, "%s: emptied, frame sent", v->name);
    CHECK(rb_batcher_pack(&b, 0, 6000, payload) == 0 && b.last_frame_us == 5000,
          "%s: nothing held, nothing packed", v->name);
  }
  CHECK(batches >= 3, "batch vectors: %d", batches);
}

static rb_telemetry sample_at(uint32_t us, int32_t left, int32_t right) {
  rb_telemetry s = {us, left, right, 0, 0, 0, 0};
  return s;
}

/* Rule 3 limits: a step of at most 65535 us and int16 count differences, across every wrap. */
static void test_batcher_fits(void) {
  rb_batcher b;
  rb_batcher_init(&b);
  rb_telemetry s = sample_at(0xFFFFFF00u, INT32_MAX - 10, INT32_MIN + 10);
  CHECK(rb_batcher_fits(&b, &s), "anything fits an empty batch");
  rb_batcher_hold(&b, &s);
  const uint32_t t = 0xFFFFFF00u;
  struct { uint32_t dt; int32_t dl, dr; int fits; } cases[] = {
      {65535, 0, 0, 1},          {65536, 0, 0, 0},           {0x100, 32767, -32768, 1},
      {0x100, 32768, 0, 0},      {0x100, 0, -32769, 0},      {0x100, -32768, 32767, 1},
      {0x100, 0x7FFFFFFF, 0, 0}, {0x80000000u, 0, 0, 0},
  };
  for (size_t k = 0; k < sizeof cases / sizeof cases[0]; k++) {
    /* counts as the device keeps them: uint32 sums, wrapping (INT32_MAX - 10 + 32767, ...) */
    const rb_telemetry n = sample_at(t + cases[k].dt,
                                     (int32_t)((uint32_t)s.left + (uint32_t)cases[k].dl),
                                     (int32_t)((uint32_t)s.right + (uint32_t)cases[k].dr));
    CHECK(rb_batcher_fits(&b, &n) == cases[k].fits, "fits case %u", (unsigned)k);
  }
  /* The step that did fit is stored exactly: hold it and read it back from the packed frame. */
  const rb_telemetry n = sample_at(t + 0x100, (int32_t)((uint32_t)s.left + 32767u),
                                   (int32_t)((uint32_t)s.right - 32768u));
  rb_batcher_hold(&b, &n);
  uint8_t p[RB_MAX_PAYLOAD];
  rb_telemetry_batch m;
  const uint8_t len = rb_batcher_pack(&b, 0, 0, p);
  CHECK(rb_unpack_telemetry_batch(p, len, &m) == 0 && m.count == 2, "two samples");
  CHECK(m.newest.mcu_us == 0 && m.steps[0].dt_us == 0x100, "time step across the wrap");
  CHECK(m.steps[0].d_left == 32767 && m.steps[0].d_right == -32768, "count steps");
  CHECK(m.newest.left == INT32_MIN + 32756, "left count wrapped");
}

/* Rule 1: due F after the previous frame, or at the newest command + F - L, both across the
 * micros() wrap; rule 2 is the caller's (hold returns the count). */
static void test_batcher_due(void) {
  rb_batcher b;
  rb_batcher_init(&b);
  const uint32_t t0 = 0xFFFE0000u; /* 131 ms before micros() wraps */
  CHECK(!rb_batcher_on(&b) && !rb_batcher_due(&b, t0), "off at init: never due");
  const rb_configure_batch on = {100, 10};
  rb_batcher_configure(&b, &on, t0);
  CHECK(rb_batcher_on(&b), "on");
  CHECK(!rb_batcher_due(&b, t0 + 99999u) && rb_batcher_due(&b, t0 + 100000u),
        "F after the Ack");
  rb_batcher_command(&b, t0 + 5000u);
  CHECK(!rb_batcher_due(&b, t0 + 94999u) && rb_batcher_due(&b, t0 + 95000u),
        "command + F - L");
  rb_batcher_command(&b, t0 + 15000u); /* the newest command counts, also later than F */
  CHECK(!rb_batcher_due(&b, t0 + 104999u) && rb_batcher_due(&b, t0 + 105000u),
        "a newer command moves the frame later");
  rb_batcher_command(&b, t0 + 99000u);
  CHECK(!rb_batcher_due(&b, t0 + 188999u) && rb_batcher_due(&b, t0 + 189000u),
        "as late as F - L after a command that came just before F");
  uint8_t p[RB_MAX_PAYLOAD];
  const rb_telemetry s = sample_at(t0 + 100000u, 1, 2);
  rb_batcher_hold(&b, &s);
  CHECK(rb_batcher_pack(&b, 0, t0 + 100000u, p) == RB_BATCH_HEAD_SIZE, "one-sample frame");
  CHECK(!rb_batcher_due(&b, t0 + 199999u) && rb_batcher_due(&b, t0 + 200000u),
        "a frame clears the command: F again");
  rb_batcher_command(&b, t0 + 105000u);
  CHECK(!rb_batcher_due(&b, t0 + 194999u) && rb_batcher_due(&b, t0 + 195000u),
        "a command after the frame");
  for (uint8_t k = 0; k < RB_MAX_BATCH; k++) {
    const rb_telemetry h = sample_at(t0 + 200000u + 5000u * k, k, -k);
    CHECK(rb_batcher_hold(&b, &h) == k + 1, "hold %u", (unsigned)k);
  }
  CHECK(rb_batcher_pack(&b, 0, t0 + 235000u, p) == RB_BATCH_HEAD_SIZE + 7 * RB_BATCH_STEP_SIZE,
        "eight samples: the largest batch");
  const rb_configure_batch off = {0, 0};
  rb_batcher_configure(&b, &off, t0 + 240000u);
  CHECK(!rb_batcher_on(&b) && !rb_batcher_due(&b, t0 + 400000u), "off again");
}

static void test_configure_batch_ranges(void) {
  struct { uint16_t f, l; int bad; } cases[] = {
      {0, 0, 0},    {0, 1, 1},   {9, 0, 1},      {10, 0, 0},     {10, 9, 0},      {10, 10, 1},
      {100, 10, 0}, {1000, 999, 0}, {1000, 1000, 1}, {1001, 0, 1}, {0xFFFF, 0xFFFF, 1},
  };
  for (size_t k = 0; k < sizeof cases / sizeof cases[0]; k++) {
    const rb_configure_batch m = {cases[k].f, cases[k].l};
    CHECK(rb_configure_batch_invalid(&m) == cases[k].bad, "ConfigureBatch(%u, %u)", cases[k].f,
          cases[k].l);
  }
  /* Payload sizes the decoder expects for a batch, from its count byte. */
  uint8_t p[RB_MAX_PAYLOAD] = {0};
  p[RB_BATCH_HEAD_SIZE - 1] = 1;
  CHECK(rb_payload_size(RB_TELEMETRY_BATCH, p, 20) == 20, "count 1: 20 bytes");
  p[RB_BATCH_HEAD_SIZE - 1] = 8;
  CHECK(rb_payload_size(RB_TELEMETRY_BATCH, p, 20) == 62, "count 8: 62 bytes");
  p[RB_BATCH_HEAD_SIZE - 1] = 9;
  CHECK(rb_payload_size(RB_TELEMETRY_BATCH, p, 62) == -2, "count 9: no size");
  p[RB_BATCH_HEAD_SIZE - 1] = 0;
  CHECK(rb_payload_size(RB_TELEMETRY_BATCH, p, 20) == -2, "count 0: no size");
  CHECK(rb_payload_size(RB_TELEMETRY_BATCH, p, 19) == 20, "no count byte: the head's size");
  CHECK(rb_payload_size(0x60, p, 0) == -1, "unknown type");
  rb_telemetry_batch m;
  m.count = 0;
  CHECK(rb_pack_telemetry_batch(&m, p) == 0, "count 0 not packed");
  m.count = RB_MAX_BATCH + 1;
  CHECK(rb_pack_telemetry_batch(&m, p) == 0, "count 9 not packed");
}

int main(void) {
  test_misc();
  test_configure_batch_ranges();
  test_batcher_vectors();
  test_batcher_fits();
  test_batcher_due();
  test_encode_vectors();
  test_decode_vectors();
  printf("host-test: %d checks, %d failures (%d encode, %d decode vectors)\n", checks, failures,
         N_ENCODE_VECTORS, N_DECODE_VECTORS);
  return failures ? 1 : 0;
}
