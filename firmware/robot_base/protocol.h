/* robot_base serial protocol: frames, COBS, CRC-16, message layouts.
 *
 * Spec: schemas/serial-protocol.md. Plain C99 with only <stdint.h>/<stddef.h>, no allocation, so
 * the same file builds for the ATmega328P and for the host test (firmware/tests/test_protocol.c).
 */
#ifndef ROBOT_BASE_PROTOCOL_H
#define ROBOT_BASE_PROTOCOL_H

#include <stddef.h>
#include <stdint.h>

#ifdef __cplusplus
extern "C" {
#endif

#define RB_PROTOCOL_VERSION 1
#define RB_MAX_PAYLOAD 64
#define RB_MAX_FRAME (2 + RB_MAX_PAYLOAD + 2)   /* type, seq, payload, crc: 68 */
#define RB_MAX_ENCODED (RB_MAX_FRAME + 1)      /* COBS overhead for < 254 bytes: 69 */
#define RB_MAX_WIRE (RB_MAX_ENCODED + 1)       /* plus the 0x00 delimiter: 70 */

enum rb_type {
  RB_HELLO_REQUEST = 0x01,
  RB_MOTOR_COMMAND = 0x02,
  RB_CONFIGURE = 0x03,
  RB_PING = 0x04,
  RB_RESET_COUNTS = 0x05,
  RB_CONFIGURE_BATCH = 0x06,
  RB_HELLO = 0x81,
  RB_TELEMETRY = 0x82,
  RB_ACK = 0x83,
  RB_PONG = 0x84,
  RB_ERROR = 0x85,
  RB_TELEMETRY_BATCH = 0x86
};

enum rb_flags {
  RB_FLAG_WATCHDOG_TRIPPED = 1u << 0,
  RB_FLAG_PWM_CLAMPED = 1u << 1,
  RB_FLAG_JUST_BOOTED = 1u << 2,
  RB_FLAG_RX_ERROR = 1u << 3
};

enum rb_capability {
  RB_CAP_ENCODER_QUADRATURE = 1u << 0,
  RB_CAP_ENCODER_BOTH_EDGES = 1u << 1,
  RB_CAP_RESET_COUNTS = 1u << 2,
  RB_CAP_CONFIGURE = 1u << 3,
  RB_CAP_TELEMETRY_BATCH = 1u << 4
};

enum rb_error_code {
  RB_ERR_BAD_LENGTH = 1,
  RB_ERR_UNKNOWN_TYPE = 2,
  RB_ERR_BAD_VALUE = 3,
  RB_ERR_VERSION_MISMATCH = 4
};

#define RB_TELEMETRY_PERIOD_MIN 5
#define RB_TELEMETRY_PERIOD_MAX 1000
#define RB_WATCHDOG_MIN 50
#define RB_WATCHDOG_MAX 5000
#define RB_DEFAULT_TELEMETRY_PERIOD 20
#define RB_DEFAULT_WATCHDOG 300
#define RB_PWM_LIMIT 255
#define RB_BATCH_FRAME_PERIOD_MIN 10 /* ConfigureBatch.frame_period_ms when not 0 (off) */
#define RB_BATCH_FRAME_PERIOD_MAX 1000
#define RB_MAX_BATCH 8               /* samples in one TelemetryBatch */
#define RB_BATCH_HEAD_SIZE 20        /* a Telemetry of the newest sample, then the count */
#define RB_BATCH_STEP_SIZE 6         /* dt_us u16, d_left i16, d_right i16 */

/* The payload size a frame of `type` must have, given its payload (a TelemetryBatch's follows
 * from its count byte): -1 for an unknown type, -2 when no size fits (a count outside
 * 1..RB_MAX_BATCH). */
int rb_payload_size(uint8_t type, const uint8_t *payload, uint8_t len);

/* CRC-16/CCITT-FALSE (poly 0x1021, init 0xFFFF, no reflection, xorout 0). */
uint16_t rb_crc16(const uint8_t *data, size_t len);

/* COBS. encode: out holds len + 1 + len / 254 bytes, no delimiter written; returns bytes written.
 * decode: in place is allowed (out == in); returns decoded length or -1 if invalid. */
size_t rb_cobs_encode(const uint8_t *in, size_t len, uint8_t *out);
int rb_cobs_decode(const uint8_t *in, size_t len, uint8_t *out);

/* One whole frame on the wire: COBS(type, seq, payload, crc LE) + 0x00 into out[RB_MAX_WIRE].
 * Returns the number of bytes to send, or 0 if len > RB_MAX_PAYLOAD. */
size_t rb_encode_frame(uint8_t type, uint8_t seq, const uint8_t *payload, uint8_t len,
                       uint8_t *out);

/* Decoder: feed one received byte at a time. Counters mirror robotd.protocol.DecoderStats. */
typedef struct {
  uint32_t frames, bytes, bad_crc, bad_cobs, bad_length, unknown_type, oversized, empty;
} rb_stats;

typedef struct {
  uint8_t buf[RB_MAX_ENCODED];
  uint8_t n;
  uint8_t discarding;
  rb_stats stats;
} rb_decoder;

typedef struct {
  uint8_t type;
  uint8_t seq;
  uint8_t len;
  const uint8_t *payload; /* points into the decoder: valid until the next rb_decoder_feed */
} rb_frame;

typedef enum {
  RB_NONE = 0,      /* no frame ended with this byte */
  RB_FRAME,         /* a good frame: *out is set */
  RB_EMPTY,         /* a 0x00 right after a 0x00 (or at start): ignored */
  RB_BAD_CRC,
  RB_BAD_COBS,
  RB_RUNT,          /* fewer than 4 decoded bytes; counted in bad_length */
  RB_BAD_LENGTH,    /* CRC good, known type, wrong payload size: out->type/seq set */
  RB_UNKNOWN_TYPE,  /* CRC good, unknown type: out->type/seq set */
  RB_OVERSIZED      /* more than RB_MAX_ENCODED bytes without 0x00; dropped until next 0x00 */
} rb_result;

void rb_decoder_init(rb_decoder *d);
rb_result rb_decoder_feed(rb_decoder *d, uint8_t byte, rb_frame *out);

/* Messages (field names as in robotd.protocol). pack: returns payload size; unpack: 0 on
 * success, -1 if len is wrong for the type. */
typedef struct { uint8_t protocol_version; } rb_hello_request;
typedef struct {
  uint8_t protocol_version, fw_major, fw_minor, fw_patch;
  uint16_t capabilities, telemetry_period_ms, watchdog_ms;
} rb_hello;
typedef struct { int16_t left, right; } rb_motor_command;
typedef struct { uint16_t telemetry_period_ms, watchdog_ms; } rb_configure;
typedef struct { uint32_t token; } rb_ping; /* also Pong */
typedef struct { uint8_t acked_type, acked_seq; } rb_ack;
typedef struct {
  uint32_t mcu_us;
  int32_t left, right;
  uint16_t flags;
  uint8_t last_motor_seq;
  int16_t pwm_left, pwm_right;
} rb_telemetry;
typedef struct { uint8_t rejected_type, rejected_seq, code; } rb_error;
typedef struct { uint16_t frame_period_ms, lead_ms; } rb_configure_batch;
/* One step of a TelemetryBatch, back in time: the older sample is dt_us earlier and its counts
 * d_left, d_right less. */
typedef struct { uint16_t dt_us; int16_t d_left, d_right; } rb_batch_step;
typedef struct {
  rb_telemetry newest;                    /* the head: the newest sample, laid out as Telemetry */
  uint8_t count;                          /* samples, 1..RB_MAX_BATCH */
  rb_batch_step steps[RB_MAX_BATCH - 1];  /* count - 1 steps, newest first */
} rb_telemetry_batch;

uint8_t rb_pack_hello_request(const rb_hello_request *m, uint8_t *p);
uint8_t rb_pack_hello(const rb_hello *m, uint8_t *p);
uint8_t rb_pack_motor_command(const rb_motor_command *m, uint8_t *p);
uint8_t rb_pack_configure(const rb_configure *m, uint8_t *p);
uint8_t rb_pack_ping(const rb_ping *m, uint8_t *p);
uint8_t rb_pack_ack(const rb_ack *m, uint8_t *p);
uint8_t rb_pack_telemetry(const rb_telemetry *m, uint8_t *p);
uint8_t rb_pack_error(const rb_error *m, uint8_t *p);
uint8_t rb_pack_configure_batch(const rb_configure_batch *m, uint8_t *p);
uint8_t rb_pack_telemetry_batch(const rb_telemetry_batch *m, uint8_t *p); /* 0: bad count */

int rb_unpack_hello_request(const uint8_t *p, uint8_t len, rb_hello_request *m);
int rb_unpack_hello(const uint8_t *p, uint8_t len, rb_hello *m);
int rb_unpack_motor_command(const uint8_t *p, uint8_t len, rb_motor_command *m);
int rb_unpack_configure(const uint8_t *p, uint8_t len, rb_configure *m);
int rb_unpack_ping(const uint8_t *p, uint8_t len, rb_ping *m);
int rb_unpack_ack(const uint8_t *p, uint8_t len, rb_ack *m);
int rb_unpack_telemetry(const uint8_t *p, uint8_t len, rb_telemetry *m);
int rb_unpack_error(const uint8_t *p, uint8_t len, rb_error *m);
int rb_unpack_configure_batch(const uint8_t *p, uint8_t len, rb_configure_batch *m);
int rb_unpack_telemetry_batch(const uint8_t *p, uint8_t len, rb_telemetry_batch *m);

/* Configure validity: 0 if both in range, else 1 (device answers Error BAD_VALUE). */
int rb_configure_invalid(const rb_configure *m);
/* ConfigureBatch validity: frame_period_ms 0 or 10..1000; lead_ms 0 when off, else below
 * frame_period_ms. 0 if valid, else 1 (BAD_VALUE). */
int rb_configure_batch_invalid(const rb_configure_batch *m);

/* Telemetry batches on the device (spec §3 ConfigureBatch): the samples held, and when the
 * next frame is due. All times are micros() values and every comparison is a uint32
 * difference, so they hold across the 71.6-minute wrap. A sample is an rb_telemetry: its
 * time and counts, and the status at it (flags are taken when the frame is sent). */
typedef struct {
  uint32_t frame_period_us, lead_us; /* frame_period_us 0: batches off */
  uint32_t last_frame_us;            /* when the previous telemetry frame was sent */
  uint32_t last_command_us;          /* arrival of the newest MotorCommand ... */
  uint8_t command_since_frame;       /* ... if one arrived since that frame */
  uint8_t n;                         /* samples held, 0..RB_MAX_BATCH */
  rb_telemetry newest;               /* the newest held sample */
  rb_batch_step older[RB_MAX_BATCH - 1]; /* older[i]: from held sample i + 1 back to i */
} rb_batcher;

void rb_batcher_init(rb_batcher *b); /* batches off, nothing held */
/* Apply a valid ConfigureBatch at now_us (the caller sends what is held first). */
void rb_batcher_configure(rb_batcher *b, const rb_configure_batch *m, uint32_t now_us);
static inline int rb_batcher_on(const rb_batcher *b) { return b->frame_period_us != 0; }
void rb_batcher_command(rb_batcher *b, uint32_t now_us); /* a MotorCommand arrived */
/* Rule 1: 1 when a frame is due at now_us: F after the previous frame or, if a MotorCommand
 * arrived since that frame, F - L after the newest such command's arrival instead. */
int rb_batcher_due(const rb_batcher *b, uint32_t now_us);
/* Rule 3: 1 if `s` can be held after the newest held sample (a step of at most 65535 us and
 * count differences within int16), or nothing is held. */
int rb_batcher_fits(const rb_batcher *b, const rb_telemetry *s);
/* Hold `s` as the newest sample (the caller made room: it fits and fewer than 8 are held);
 * returns the number held (rule 2 at RB_MAX_BATCH). */
uint8_t rb_batcher_hold(rb_batcher *b, const rb_telemetry *s);
/* The held samples as a TelemetryBatch payload in p (status of the newest, `flags` as given),
 * then nothing is held and a frame counts as sent at now_us. Returns the payload size, 0 if
 * nothing was held (then nothing changes). */
uint8_t rb_batcher_pack(rb_batcher *b, uint16_t flags, uint32_t now_us, uint8_t *p);

/* PWM clamp to -255..255; sets *clamped to 1 when the value was out of range. */
int16_t rb_clamp_pwm(int16_t value, uint8_t *clamped);

#ifdef __cplusplus
}
#endif
#endif
