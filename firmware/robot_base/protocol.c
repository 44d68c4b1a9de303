/* robot_base serial protocol, see protocol.h and schemas/serial-protocol.md. */
#include "protocol.h"

static int batch_size(uint8_t count) {
  if (count < 1 || count > RB_MAX_BATCH) return -2;
  return RB_BATCH_HEAD_SIZE + RB_BATCH_STEP_SIZE * (count - 1);
}

int rb_payload_size(uint8_t type, const uint8_t *payload, uint8_t len) {
  switch (type) {
    case RB_HELLO_REQUEST: return 1;
    case RB_MOTOR_COMMAND: return 4;
    case RB_CONFIGURE: return 4;
    case RB_PING: return 4;
    case RB_RESET_COUNTS: return 0;
    case RB_CONFIGURE_BATCH: return 4;
    case RB_HELLO: return 10;
    case RB_TELEMETRY: return 19;
    case RB_ACK: return 2;
    case RB_PONG: return 4;
    case RB_ERROR: return 3;
    case RB_TELEMETRY_BATCH:  /* too short to hold the count: the head's size is the one missed */
      return len < RB_BATCH_HEAD_SIZE ? RB_BATCH_HEAD_SIZE
                                      : batch_size(payload[RB_BATCH_HEAD_SIZE - 1]);
    default: return -1;
  }
}

/* Bitwise, not a 512-byte table: frames are <= 68 bytes, flash is worth more than the cycles. */
uint16_t rb_crc16(const uint8_t *data, size_t len) {
  uint16_t crc = 0xFFFF;
  while (len--) {
    crc ^= (uint16_t)(*data++) << 8;
    for (uint8_t i = 0; i < 8; i++) {
      crc = (crc & 0x8000) ? (uint16_t)((crc << 1) ^ 0x1021) : (uint16_t)(crc << 1);
    }
  }
  return crc;
}

size_t rb_cobs_encode(const uint8_t *in, size_t len, uint8_t *out) {
  size_t code_at = 0, o = 1;
  uint8_t code = 1;
  for (size_t i = 0; i < len; i++) {
    if (in[i] == 0) {
      out[code_at] = code;
      code_at = o++;
      code = 1;
    } else {
      out[o++] = in[i];
      if (++code == 0xFF) { /* full block of 254 data bytes, no zero implied */
        out[code_at] = code;
        code_at = o++;
        code = 1;
      }
    }
  }
  out[code_at] = code;
  return o;
}

int rb_cobs_decode(const uint8_t *in, size_t len, uint8_t *out) {
  size_t i = 0, o = 0;
  while (i < len) {
    uint8_t code = in[i];
    if (code == 0 || i + code > len) return -1;
    i++;
    for (uint8_t k = 1; k < code; k++) {
      if (in[i] == 0) return -1;
      out[o++] = in[i++];
    }
    if (code != 0xFF && i < len) out[o++] = 0;
  }
  return (int)o;
}

size_t rb_encode_frame(uint8_t type, uint8_t seq, const uint8_t *payload, uint8_t len,
                       uint8_t *out) {
  uint8_t raw[RB_MAX_FRAME];
  if (len > RB_MAX_PAYLOAD) return 0;
  raw[0] = type;
  raw[1] = seq;
  for (uint8_t i = 0; i < len; i++) raw[2 + i] = payload[i];
  uint16_t crc = rb_crc16(raw, (size_t)len + 2);
  raw[2 + len] = (uint8_t)(crc & 0xFF);
  raw[3 + len] = (uint8_t)(crc >> 8);
  size_t n = rb_cobs_encode(raw, (size_t)len + 4, out);
  out[n++] = 0;
  return n;
}

void rb_decoder_init(rb_decoder *d) {
  uint8_t *p = (uint8_t *)d;
  for (size_t i = 0; i < sizeof *d; i++) p[i] = 0;
}

static rb_result complete(rb_decoder *d, rb_frame *out) {
  int n = rb_cobs_decode(d->buf, d->n, d->buf); /* in place: output never overtakes input */
  if (n < 0) { d->stats.bad_cobs++; return RB_BAD_COBS; }
  if (n < 4) { d->stats.bad_length++; return RB_RUNT; }
  uint16_t crc = (uint16_t)d->buf[n - 2] | (uint16_t)((uint16_t)d->buf[n - 1] << 8);
  if (rb_crc16(d->buf, (size_t)n - 2) != crc) { d->stats.bad_crc++; return RB_BAD_CRC; }
  out->type = d->buf[0];
  out->seq = d->buf[1];
  out->len = (uint8_t)(n - 4);
  out->payload = d->buf + 2;
  int expected = rb_payload_size(out->type, out->payload, out->len);
  if (expected == -1) { d->stats.unknown_type++; return RB_UNKNOWN_TYPE; }
  if (expected != out->len) { d->stats.bad_length++; return RB_BAD_LENGTH; }
  d->stats.frames++;
  return RB_FRAME;
}

rb_result rb_decoder_feed(rb_decoder *d, uint8_t byte, rb_frame *out) {
  d->stats.bytes++;
  if (byte != 0) {
    if (d->discarding) return RB_NONE;
    if (d->n == RB_MAX_ENCODED) { /* bounded buffer: drop the run, resync at the next 0x00 */
      d->n = 0;
      d->discarding = 1;
      d->stats.oversized++;
      return RB_OVERSIZED;
    }
    d->buf[d->n++] = byte;
    return RB_NONE;
  }
  if (d->discarding) { d->discarding = 0; return RB_NONE; }
  if (d->n == 0) { d->stats.empty++; return RB_EMPTY; }
  rb_result r = complete(d, out);
  d->n = 0;
  return r;
}

/* Little-endian field access, byte by byte: portable whatever the host's endianness. */
static void put16(uint8_t *p, uint16_t v) { p[0] = (uint8_t)v; p[1] = (uint8_t)(v >> 8); }
static void put32(uint8_t *p, uint32_t v) {
  put16(p, (uint16_t)v);
  put16(p + 2, (uint16_t)(v >> 16));
}
static uint16_t get16(const uint8_t *p) { return (uint16_t)(p[0] | ((uint16_t)p[1] << 8)); }
static uint32_t get32(const uint8_t *p) {
  return (uint32_t)get16(p) | ((uint32_t)get16(p + 2) << 16);
}

uint8_t rb_pack_hello_request(const rb_hello_request *m, uint8_t *p) {
  p[0] = m->protocol_version;
  return 1;
}
uint8_t rb_pack_hello(const rb_hello *m, uint8_t *p) {
  p[0] = m->protocol_version;
  p[1] = m->fw_major;
  p[2] = m->fw_minor;
  p[3] = m->fw_patch;
  put16(p + 4, m->capabilities);
  put16(p + 6, m->telemetry_period_ms);
  put16(p + 8, m->watchdog_ms);
  return 10;
}
uint8_t rb_pack_motor_command(const rb_motor_command *m, uint8_t *p) {
  put16(p, (uint16_t)m->left);
  put16(p + 2, (uint16_t)m->right);
  return 4;
}
uint8_t rb_pack_configure(const rb_configure *m, uint8_t *p) {
  put16(p, m->telemetry_period_ms);
  put16(p + 2, m->watchdog_ms);
  return 4;
}
uint8_t rb_pack_ping(const rb_ping *m, uint8_t *p) {
  put32(p, m->token);
  return 4;
}
uint8_t rb_pack_ack(const rb_ack *m, uint8_t *p) {
  p[0] = m->acked_type;
  p[1] = m->acked_seq;
  return 2;
}
uint8_t rb_pack_telemetry(const rb_telemetry *m, uint8_t *p) {
  put32(p, m->mcu_us);
  put32(p + 4, (uint32_t)m->left);
  put32(p + 8, (uint32_t)m->right);
  put16(p + 12, m->flags);
  p[14] = m->last_motor_seq;
  put16(p + 15, (uint16_t)m->pwm_left);
  put16(p + 17, (uint16_t)m->pwm_right);
  return 19;
}
uint8_t rb_pack_error(const rb_error *m, uint8_t *p) {
  p[0] = m->rejected_type;
  p[1] = m->rejected_seq;
  p[2] = m->code;
  return 3;
}
uint8_t rb_pack_configure_batch(const rb_configure_batch *m, uint8_t *p) {
  put16(p, m->frame_period_ms);
  put16(p + 2, m->lead_ms);
  return 4;
}
static void put_step(uint8_t *p, uint8_t k, const rb_batch_step *s) {
  uint8_t *q = p + RB_BATCH_HEAD_SIZE + RB_BATCH_STEP_SIZE * k;
  put16(q, s->dt_us);
  put16(q + 2, (uint16_t)s->d_left);
  put16(q + 4, (uint16_t)s->d_right);
}
uint8_t rb_pack_telemetry_batch(const rb_telemetry_batch *m, uint8_t *p) {
  const int size = batch_size(m->count);
  if (size < 0) return 0;
  rb_pack_telemetry(&m->newest, p);
  p[RB_BATCH_HEAD_SIZE - 1] = m->count;
  for (uint8_t k = 0; k + 1 < m->count; k++) put_step(p, k, &m->steps[k]);
  return (uint8_t)size;
}

int rb_unpack_hello_request(const uint8_t *p, uint8_t len, rb_hello_request *m) {
  if (len != 1) return -1;
  m->protocol_version = p[0];
  return 0;
}
int rb_unpack_hello(const uint8_t *p, uint8_t len, rb_hello *m) {
  if (len != 10) return -1;
  m->protocol_version = p[0];
  m->fw_major = p[1];
  m->fw_minor = p[2];
  m->fw_patch = p[3];
  m->capabilities = get16(p + 4);
  m->telemetry_period_ms = get16(p + 6);
  m->watchdog_ms = get16(p + 8);
  return 0;
}
int rb_unpack_motor_command(const uint8_t *p, uint8_t len, rb_motor_command *m) {
  if (len != 4) return -1;
  m->left = (int16_t)get16(p);
  m->right = (int16_t)get16(p + 2);
  return 0;
}
int rb_unpack_configure(const uint8_t *p, uint8_t len, rb_configure *m) {
  if (len != 4) return -1;
  m->telemetry_period_ms = get16(p);
  m->watchdog_ms = get16(p + 2);
  return 0;
}
int rb_unpack_ping(const uint8_t *p, uint8_t len, rb_ping *m) {
  if (len != 4) return -1;
  m->token = get32(p);
  return 0;
}
int rb_unpack_ack(const uint8_t *p, uint8_t len, rb_ack *m) {
  if (len != 2) return -1;
  m->acked_type = p[0];
  m->acked_seq = p[1];
  return 0;
}
int rb_unpack_telemetry(const uint8_t *p, uint8_t len, rb_telemetry *m) {
  if (len != 19) return -1;
  m->mcu_us = get32(p);
  m->left = (int32_t)get32(p + 4);
  m->right = (int32_t)get32(p + 8);
  m->flags = get16(p + 12);
  m->last_motor_seq = p[14];
  m->pwm_left = (int16_t)get16(p + 15);
  m->pwm_right = (int16_t)get16(p + 17);
  return 0;
}
int rb_unpack_error(const uint8_t *p, uint8_t len, rb_error *m) {
  if (len != 3) return -1;
  m->rejected_type = p[0];
  m->rejected_seq = p[1];
  m->code = p[2];
  return 0;
}
int rb_unpack_configure_batch(const uint8_t *p, uint8_t len, rb_configure_batch *m) {
  if (len != 4) return -1;
  m->frame_period_ms = get16(p);
  m->lead_ms = get16(p + 2);
  return 0;
}
int rb_unpack_telemetry_batch(const uint8_t *p, uint8_t len, rb_telemetry_batch *m) {
  if (rb_payload_size(RB_TELEMETRY_BATCH, p, len) != len) return -1;
  rb_unpack_telemetry(p, RB_BATCH_HEAD_SIZE - 1, &m->newest);
  m->count = p[RB_BATCH_HEAD_SIZE - 1];
  for (uint8_t k = 0; k + 1 < m->count; k++) {
    const uint8_t *q = p + RB_BATCH_HEAD_SIZE + RB_BATCH_STEP_SIZE * k;
    m->steps[k].dt_us = get16(q);
    m->steps[k].d_left = (int16_t)get16(q + 2);
    m->steps[k].d_right = (int16_t)get16(q + 4);
  }
  return 0;
}

int rb_configure_invalid(const rb_configure *m) {
  return m->telemetry_period_ms < RB_TELEMETRY_PERIOD_MIN ||
         m->telemetry_period_ms > RB_TELEMETRY_PERIOD_MAX ||
         m->watchdog_ms < RB_WATCHDOG_MIN || m->watchdog_ms > RB_WATCHDOG_MAX;
}

int rb_configure_batch_invalid(const rb_configure_batch *m) {
  if (m->frame_period_ms == 0) return m->lead_ms != 0;
  return m->frame_period_ms < RB_BATCH_FRAME_PERIOD_MIN ||
         m->frame_period_ms > RB_BATCH_FRAME_PERIOD_MAX || m->lead_ms >= m->frame_period_ms;
}

int16_t rb_clamp_pwm(int16_t value, uint8_t *clamped) {
  if (value > RB_PWM_LIMIT) { *clamped = 1; return RB_PWM_LIMIT; }
  if (value < -RB_PWM_LIMIT) { *clamped = 1; return -RB_PWM_LIMIT; }
  return value;
}

void rb_batcher_init(rb_batcher *b) {
  uint8_t *p = (uint8_t *)b;
  for (size_t i = 0; i < sizeof *b; i++) p[i] = 0;
}

void rb_batcher_configure(rb_batcher *b, const rb_configure_batch *m, uint32_t now_us) {
  b->frame_period_us = (uint32_t)m->frame_period_ms * 1000UL;
  b->lead_us = (uint32_t)m->lead_ms * 1000UL;
  b->last_frame_us = now_us; /* the first frame is due one period after the Ack at the latest */
  b->command_since_frame = 0;
}

void rb_batcher_command(rb_batcher *b, uint32_t now_us) {
  b->last_command_us = now_us;
  b->command_since_frame = 1;
}

int rb_batcher_due(const rb_batcher *b, uint32_t now_us) {
  if (!rb_batcher_on(b)) return 0;
  /* Offsets from the previous frame, so that nothing compares absolute micros() values. */
  uint32_t due = b->frame_period_us;
  /* The newest command re-arms it, earlier or later than F: frames stay L ahead of a host's
   * commands whether its period is a little shorter or longer than F in our time. */
  if (b->command_since_frame)
    due = (b->last_command_us - b->last_frame_us) + b->frame_period_us - b->lead_us;
  return now_us - b->last_frame_us >= due;
}

/* A uint32 difference read as int32 fits int16 (written without a signed overflow). */
static int fits_i16(uint32_t diff) { return diff <= 0x7FFFUL || diff >= 0xFFFF8000UL; }

int rb_batcher_fits(const rb_batcher *b, const rb_telemetry *s) {
  if (b->n == 0) return 1;
  return s->mcu_us - b->newest.mcu_us <= 0xFFFFUL &&
         fits_i16((uint32_t)s->left - (uint32_t)b->newest.left) &&
         fits_i16((uint32_t)s->right - (uint32_t)b->newest.right);
}

uint8_t rb_batcher_hold(rb_batcher *b, const rb_telemetry *s) {
  if (b->n > 0) {
    rb_batch_step *step = &b->older[b->n - 1];
    step->dt_us = (uint16_t)(s->mcu_us - b->newest.mcu_us);
    step->d_left = (int16_t)(uint16_t)((uint32_t)s->left - (uint32_t)b->newest.left);
    step->d_right = (int16_t)(uint16_t)((uint32_t)s->right - (uint32_t)b->newest.right);
  }
  b->newest = *s;
  return ++b->n;
}

uint8_t rb_batcher_pack(rb_batcher *b, uint16_t flags, uint32_t now_us, uint8_t *p) {
  const uint8_t n = b->n;
  if (n == 0) return 0;
  /* Straight from the held state into p: no second copy of the batch on the stack. */
  rb_telemetry head = b->newest;
  head.flags = flags;
  rb_pack_telemetry(&head, p);
  p[RB_BATCH_HEAD_SIZE - 1] = n;
  for (uint8_t k = 0; k + 1 < n; k++) put_step(p, k, &b->older[n - 2 - k]); /* newest first */
  b->n = 0;
  b->last_frame_us = now_us;
  b->command_since_frame = 0;
  return (uint8_t)batch_size(n);
}
