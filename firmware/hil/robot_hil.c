/*
 * robot_hil: runs the robot_base firmware ELF in simavr as an Arduino Uno (ATmega328P, 16 MHz),
 * with UART0 on a raw pty, two DC motors + quadrature encoders modelled from the PWM pins,
 * simulated time paced to wall time, DTR-style reset when a client opens the pty, and a CSV
 * trace of what the motors did. See README.md for the CLI and the simavr 1.6 traps handled here.
 */
#define _GNU_SOURCE
#include <errno.h>
#include <fcntl.h>
#include <getopt.h>
#include <math.h>
#include <poll.h>
#include <pty.h>
#include <signal.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/prctl.h>
#include <sys/stat.h>
#include <termios.h>
#include <time.h>
#include <unistd.h>

#include <avr_extint.h>
#include <avr_ioport.h>
#include <avr_uart.h>
#include <sim_avr.h>
#include <sim_elf.h>
#include <sim_io.h>
#include <sim_irq.h>
#include <sim_time.h>

#define MCU "atmega328p"
#define F_CPU_HZ 16000000UL

/* ATmega328P data-space addresses (datasheet, register summary). Hard-coded because the host
 * build has no avr-libc headers, and we read them straight out of avr->data. */
enum {
	R_PINB = 0x23, R_DDRB = 0x24, R_PORTB = 0x25,
	R_PIND = 0x29, R_DDRD = 0x2A, R_PORTD = 0x2B,
	R_TCCR0A = 0x44, R_TCCR0B = 0x45, R_OCR0A = 0x47, R_OCR0B = 0x48,
	R_TCCR1A = 0x80, R_TCCR1B = 0x81, R_ICR1L = 0x86, R_ICR1H = 0x87,
	R_OCR1AL = 0x88, R_OCR1AH = 0x89, R_OCR1BL = 0x8A, R_OCR1BH = 0x8B,
	R_TCCR2A = 0xB0, R_TCCR2B = 0xB1, R_OCR2A = 0xB3, R_OCR2B = 0xB4,
	R_UCSR0A = 0xC0, R_UBRR0L = 0xC4, R_UBRR0H = 0xC5,
};

/* ---------------------------------------------------------------- options */

typedef struct {
	const char *elf;
	const char *link;
	const char *trace;
	double speed;          /* sim seconds per wall second; 0 = as fast as possible */
	double duration;       /* sim seconds; 0 = forever */
	double trace_period;   /* s */
	double gain;           /* wheel rad/s at full duty */
	double tau;            /* s, first-order time constant */
	double deadband;       /* duty fraction below which the motor does not turn */
	double cpr;            /* counts per wheel revolution, in --decode units */
	int decode;            /* 1, 2 or 4: what a "count" is (see README) */
	int sign[2];           /* encoder direction on the pins per wheel (+1: A leads B forward) */
	double boot_delay;     /* s the chip stays in reset after a DTR reset */
	int reset_on_open;
	int strict_lvl_trig;   /* keep simavr's default (trap b), for measurement only */
	int no_external;       /* skip AVR_IOCTL_IOPORT_SET_EXTERNAL (trap c), for measurement only */
	int verbose;
} options_t;

static options_t opt = {
	/* Motor defaults = robotd.sim's MotorParams (0.0911 rad/s per PWM above a 25 PWM deadband,
	 * 70 ms) and the daemon's default 374 counts/rev, so the daemon's default gains fit. */
	.speed = 1.0, .trace_period = 0.005, .gain = 20.95, .tau = 0.07, .deadband = 25.0 / 255.0,
	.cpr = 374.0, .decode = 2, .reset_on_open = 1,
	/* robot_base's LEFT/RIGHT_ENCODER_SIGN: the right encoder is mounted mirrored */
	.sign = { 1, -1 },
};

/* ---------------------------------------------------------------- state */

static avr_t *avr;
static volatile sig_atomic_t stop_requested;
static uint64_t cycles_per_step;        /* motor model step */
static uint64_t cycles_per_trace;

/* pty bridge */
static int master_fd = -1;
static char pty_name[128];
static int client_open;
static int reset_pending;
static uint64_t hold_until_cycle;       /* boot delay: CPU held in reset until then */
static int held;

#define BUF_SIZE 65536
typedef struct { uint8_t b[BUF_SIZE]; size_t head, len; } ring_t;
static ring_t host_in, host_out;        /* pty -> AVR RX, AVR TX -> pty */
static uint64_t rx_bytes, tx_bytes, tx_dropped, resets, lag_events, warnings;
static int uart_xoff;
static avr_irq_t *uart_in_irq;

/* wheels: 0 = left, 1 = right */
typedef struct {
	double speed;        /* rad/s */
	double steps;        /* quadrature steps travelled (4 per encoder cycle), real-valued */
	long emitted;        /* quadrature steps shown on the pins */
	long backlog_max;
	char a_port, b_port;
	int a_bit, b_bit;
	avr_irq_t *a_irq, *b_irq;
} wheel_t;
static wheel_t wheels[2] = {
	{ .a_port = 'D', .a_bit = 2, .b_port = 'D', .b_bit = 7 },  /* pins 2 (INT0), 7 */
	{ .a_port = 'D', .a_bit = 3, .b_port = 'B', .b_bit = 0 },  /* pins 3 (INT1), 8 */
};
static uint8_t ext_value_d, ext_value_b;  /* levels we drive on the encoder pins */
static const uint8_t ext_mask_d = (1 << 2) | (1 << 3) | (1 << 7), ext_mask_b = (1 << 0);

/* PWM pins: Arduino pin, timer, compare unit (0 = A, 1 = B), port, bit */
typedef struct {
	int arduino_pin, timer, comp;
	char port;
	int bit;
	avr_irq_t *irq;
	/* pin-level meter: time-integral of the pin's IRQ value */
	int level;
	uint64_t since, high_cycles;
} pwm_pin_t;
static pwm_pin_t pwm_pins[4] = {
	{ .arduino_pin = 5, .timer = 0, .comp = 1, .port = 'D', .bit = 5 },   /* OC0B */
	{ .arduino_pin = 6, .timer = 0, .comp = 0, .port = 'D', .bit = 6 },   /* OC0A */
	{ .arduino_pin = 10, .timer = 1, .comp = 1, .port = 'B', .bit = 2 },  /* OC1B */
	{ .arduino_pin = 11, .timer = 2, .comp = 0, .port = 'B', .bit = 3 },  /* OC2A */
};

static FILE *trace_fp;
static uint64_t trace_last_cycle;

/* ---------------------------------------------------------------- helpers */

static double now_wall(void)
{
	struct timespec ts;
	clock_gettime(CLOCK_MONOTONIC, &ts);
	return ts.tv_sec + ts.tv_nsec * 1e-9;
}

static double sim_seconds(void) { return (double)avr->cycle / avr->frequency; }

static void die(const char *fmt, ...)
{
	va_list ap;
	va_start(ap, fmt);
	fputs("robot_hil: ", stderr);
	vfprintf(stderr, fmt, ap);
	fputc('\n', stderr);
	va_end(ap);
	exit(2);
}

static size_t ring_put(ring_t *r, const uint8_t *d, size_t n)
{
	size_t put = 0;
	while (put < n && r->len < BUF_SIZE) {
		r->b[(r->head + r->len) % BUF_SIZE] = d[put++];
		r->len++;
	}
	return put;
}

static int ring_get(ring_t *r)
{
	if (!r->len)
		return -1;
	uint8_t v = r->b[r->head];
	r->head = (r->head + 1) % BUF_SIZE;
	r->len--;
	return v;
}

static void ring_clear(ring_t *r) { r->head = r->len = 0; }

/* simavr warnings go through here so that the "unsupported timer mode" trap is visible */
static void hil_logger(avr_t *a, const int level, const char *fmt, va_list ap)
{
	(void)a;
	if (level <= LOG_WARNING) {
		warnings++;
		if (!opt.verbose && warnings > 5)
			return;
	} else if (!opt.verbose) {
		return;
	}
	fputs("simavr: ", stderr);
	vfprintf(stderr, fmt, ap);
}

/* The main loop paces time; simavr's default sleep callback would usleep on its own. */
static void no_sleep(avr_t *a, avr_cycle_count_t how_long) { (void)a; (void)how_long; }

/* ---------------------------------------------------------------- PWM decoding (trap a) */

static uint16_t reg16(int lo, int hi) { return avr->data[lo] | (avr->data[hi] << 8); }

/*
 * Duty cycle (0..1) of a PWM pin from the timer registers: WGM, COM, OCR, TOP, DDR, PORT.
 * simavr 1.6 has no phase-correct 8-bit mode on timers 1 and 2 of the 328P (upstream #442),
 * so pins 9/10/11/3 never toggle there; reading the registers works for every mode.
 */
static double pwm_duty(const pwm_pin_t *p)
{
	int ddr = p->port == 'D' ? R_DDRD : R_DDRB;
	int port = p->port == 'D' ? R_PORTD : R_PORTB;
	int pinr = p->port == 'D' ? R_PIND : R_PINB;
	if (!(avr->data[ddr] & (1 << p->bit)))
		return 0.0;   /* input pin: not driving the motor driver */
	int port_level = (avr->data[port] >> p->bit) & 1;

	int tccra, tccrb;
	unsigned ocr, ocra;
	switch (p->timer) {
	case 0: tccra = R_TCCR0A; tccrb = R_TCCR0B; ocra = avr->data[R_OCR0A];
		ocr = p->comp ? avr->data[R_OCR0B] : ocra; break;
	case 1: tccra = R_TCCR1A; tccrb = R_TCCR1B; ocra = reg16(R_OCR1AL, R_OCR1AH);
		ocr = p->comp ? reg16(R_OCR1BL, R_OCR1BH) : ocra; break;
	default: tccra = R_TCCR2A; tccrb = R_TCCR2B; ocra = avr->data[R_OCR2A];
		ocr = p->comp ? avr->data[R_OCR2B] : ocra; break;
	}
	int com = (avr->data[tccra] >> (p->comp ? 4 : 6)) & 3;
	if (com == 0)
		return port_level;          /* normal port operation (analogWrite 0/255 end up here) */
	if ((avr->data[tccrb] & 7) == 0)
		return (avr->data[pinr] >> p->bit) & 1;   /* timer stopped: pin holds its level */

	int fast = 0;
	unsigned top = 0;
	if (p->timer == 1) {
		int wgm = (avr->data[tccra] & 3) | ((avr->data[tccrb] >> 3) & 3) << 2;
		switch (wgm) {
		case 1: top = 0xFF; break;
		case 2: top = 0x1FF; break;
		case 3: top = 0x3FF; break;
		case 5: top = 0xFF; fast = 1; break;
		case 6: top = 0x1FF; fast = 1; break;
		case 7: top = 0x3FF; fast = 1; break;
		case 8: case 10: top = reg16(R_ICR1L, R_ICR1H); break;
		case 9: case 11: top = ocra; break;
		case 14: top = reg16(R_ICR1L, R_ICR1H); fast = 1; break;
		case 15: top = ocra; fast = 1; break;
		default: return com == 1 ? 0.5 : port_level;   /* normal/CTC: toggle = square wave */
		}
		if ((wgm == 9 || wgm == 11 || wgm == 15) && !p->comp)
			return com == 1 ? 0.5 : 0.0;   /* OCR1A is TOP: only toggle is meaningful */
	} else {
		int wgm = (avr->data[tccra] & 3) | ((avr->data[tccrb] >> 3) & 1) << 2;
		switch (wgm) {
		case 1: top = 0xFF; break;
		case 3: top = 0xFF; fast = 1; break;
		case 5: top = ocra; break;
		case 7: top = ocra; fast = 1; break;
		default: return com == 1 ? 0.5 : port_level;
		}
		if ((wgm == 5 || wgm == 7) && !p->comp)
			return com == 1 ? 0.5 : 0.0;
	}
	if (com == 1)
		return port_level;   /* COM=01 in PWM modes leaves OCnB disconnected */
	if (top == 0)
		return 0.0;
	double d;
	if (fast)
		d = ocr >= top ? 1.0 : (ocr + 1.0) / (top + 1.0);
	else
		d = ocr >= top ? 1.0 : (double)ocr / top;
	return com == 2 ? d : 1.0 - d;
}

/* ---------------------------------------------------------------- pin-level meter */

static void pwm_pin_notify(avr_irq_t *irq, uint32_t value, void *param)
{
	(void)irq;
	pwm_pin_t *p = param;
	int level = (value & 0xff) ? 1 : 0;
	if (level == p->level)
		return;
	if (p->level)
		p->high_cycles += avr->cycle - p->since;
	p->level = level;
	p->since = avr->cycle;
}

static double pin_meter_take(pwm_pin_t *p, uint64_t window)
{
	if (p->level)
		p->high_cycles += avr->cycle - p->since;
	p->since = avr->cycle;
	double d = window ? (double)p->high_cycles / window : 0.0;
	p->high_cycles = 0;
	return d;
}

/* ---------------------------------------------------------------- motor + encoder model */

/* Gray sequence, forward = A leads B: 00 -> 10 -> 11 -> 01 (A in bit 1, B in bit 0). */
static const uint8_t quad_ab[4] = { 0x0, 0x2, 0x3, 0x1 };

static long floor_div(long a, long b) { long q = a / b; return (a % b && (a < 0) != (b < 0)) ? q - 1 : q; }

/* The count a decoder with the matching sign reports (see --decode): the firmware sees
 * `emitted` quadrature steps on its pins and multiplies by its encoder sign, so this increases
 * when the wheel turns forward. */
static long wheel_count(int i)
{
	long e = wheels[i].emitted, n;
	switch (opt.decode) {
	case 4: n = e; break;
	case 1: n = floor_div(e + 3, 4); break;
	default: n = floor_div(e + 1, 2); break;
	}
	return n * opt.sign[i];
}

static void drive_pin(char port, int bit, avr_irq_t *irq, int level)
{
	uint8_t *val = port == 'D' ? &ext_value_d : &ext_value_b;
	*val = (*val & ~(1 << bit)) | (level << bit);
	if (!opt.no_external) {
		/* Trap c: the pin is externally driven; port writes must not re-assert the pull-up. */
		avr_ioport_external_t ext = {
			.name = port, .mask = port == 'D' ? ext_mask_d : ext_mask_b, .value = *val,
		};
		avr_ioctl(avr, AVR_IOCTL_IOPORT_SET_EXTERNAL(port), &ext);
	}
	avr_raise_irq(irq, level);
}

static void wheel_show(wheel_t *w)
{
	uint8_t ab = quad_ab[((w->emitted % 4) + 4) % 4];
	drive_pin(w->a_port, w->a_bit, w->a_irq, (ab >> 1) & 1);
	drive_pin(w->b_port, w->b_bit, w->b_irq, ab & 1);
}

static double wheel_drive(int i)
{
	/* left: + pin 5, - pin 6; right: + pin 10, - pin 11 */
	double u = pwm_duty(&pwm_pins[2 * i]) - pwm_duty(&pwm_pins[2 * i + 1]);
	double mag = fabs(u);
	if (mag <= opt.deadband)
		return 0.0;
	double eff = (mag - opt.deadband) / (1.0 - opt.deadband);
	return (u > 0 ? eff : -eff) * opt.gain;
}

static avr_cycle_count_t motor_step(avr_t *a, avr_cycle_count_t when, void *param)
{
	(void)param;
	double dt = (double)cycles_per_step / a->frequency;
	double alpha = 1.0 - exp(-dt / opt.tau);
	double steps_per_rad = opt.cpr * 4.0 / opt.decode / (2.0 * M_PI);
	for (int i = 0; i < 2; i++) {
		wheel_t *w = &wheels[i];
		w->speed += (wheel_drive(i) - w->speed) * alpha;
		w->steps += w->speed * dt * steps_per_rad * opt.sign[i];
		long target = (long)floor(w->steps);
		/* One quadrature step per model step, so the firmware can see every edge. */
		if (target > w->emitted) {
			w->emitted++;
			wheel_show(w);
		} else if (target < w->emitted) {
			w->emitted--;
			wheel_show(w);
		}
		long backlog = labs(target - w->emitted);
		if (backlog > w->backlog_max)
			w->backlog_max = backlog;
	}
	return when + cycles_per_step;
}

/* ---------------------------------------------------------------- trace */

static avr_cycle_count_t trace_step(avr_t *a, avr_cycle_count_t when, void *param)
{
	(void)param;
	uint64_t window = a->cycle - trace_last_cycle;
	trace_last_cycle = a->cycle;
	double meas[4];
	for (int i = 0; i < 4; i++)
		meas[i] = pin_meter_take(&pwm_pins[i], window);
	if (trace_fp) {
		fprintf(trace_fp, "%.6f,%.4f,%.4f,%.4f,%.4f,%ld,%ld,%.4f,%.4f,%.4f,%.4f,%.4f,%.4f,"
			"%llu,%llu,%d,%llu\n",
			sim_seconds(),
			pwm_duty(&pwm_pins[0]), pwm_duty(&pwm_pins[1]),
			pwm_duty(&pwm_pins[2]), pwm_duty(&pwm_pins[3]),
			wheel_count(0), wheel_count(1),
			wheels[0].speed, wheels[1].speed,
			meas[0], meas[1], meas[2], meas[3],
			(unsigned long long)rx_bytes, (unsigned long long)tx_bytes,
			client_open, (unsigned long long)resets);
	}
	return when + cycles_per_trace;
}

/* ---------------------------------------------------------------- UART bridge */

static void uart_out_notify(avr_irq_t *irq, uint32_t value, void *param)
{
	(void)irq; (void)param;
	tx_bytes++;
	uint8_t b = value;
	if (!client_open || ring_put(&host_out, &b, 1) != 1)
		tx_dropped++;   /* nobody listening (as a real Uno's bytes vanish), or client stalled */
}

/* simavr's RX FIFO flow control: hold host bytes while it says XOFF (fifo full). */
static void uart_xon_notify(avr_irq_t *irq, uint32_t value, void *param)
{
	(void)irq; (void)param;
	if (value)
		uart_xoff = 0;
}

static void uart_xoff_notify(avr_irq_t *irq, uint32_t value, void *param)
{
	(void)irq; (void)param;
	uart_xoff = value != 0;
}

/* Cycles per UART frame (10 bits) at the baud rate the firmware programmed. */
static uint64_t uart_frame_cycles(void)
{
	unsigned ubrr = avr->data[R_UBRR0L] | ((avr->data[R_UBRR0H] & 0x0f) << 8);
	unsigned div = (avr->data[R_UCSR0A] & 0x02) ? 8 : 16;   /* U2X0 */
	return 10ULL * div * (ubrr + 1);
}

/* Feed host bytes to the AVR at line rate, as a real UART would deliver them. */
static avr_cycle_count_t uart_feed(avr_t *a, avr_cycle_count_t when, void *param)
{
	(void)a; (void)param;
	if (host_in.len && !uart_xoff) {
		int b = ring_get(&host_in);
		rx_bytes++;
		avr_raise_irq(uart_in_irq, (uint32_t)b);
	}
	return when + uart_frame_cycles();
}

/* ---------------------------------------------------------------- chip setup / reset */

static void apply_traps_and_timers(void)
{
	/* Trap b: strict level triggering polls every cycle while INT0/1 is low in ISC=00
	 * (the reset value), slowing simulation several times; avr_reset turns it back on. */
	if (!opt.strict_lvl_trig) {
		avr_extint_set_strict_lvl_trig(avr, 0, 0);
		avr_extint_set_strict_lvl_trig(avr, 1, 0);
	}
	/* avr_reset zeroed the PIN registers but the (filtered) pin IRQs still hold our levels:
	 * put the driven levels back into PINB/PIND directly. */
	avr->data[R_PIND] = (avr->data[R_PIND] & ~ext_mask_d) | ext_value_d;
	avr->data[R_PINB] = (avr->data[R_PINB] & ~ext_mask_b) | ext_value_b;
	if (!opt.no_external) {
		avr_ioport_external_t d = { .name = 'D', .mask = ext_mask_d, .value = ext_value_d };
		avr_ioport_external_t b = { .name = 'B', .mask = ext_mask_b, .value = ext_value_b };
		avr_ioctl(avr, AVR_IOCTL_IOPORT_SET_EXTERNAL('D'), &d);
		avr_ioctl(avr, AVR_IOCTL_IOPORT_SET_EXTERNAL('B'), &b);
	}
	/* avr_reset also drops every cycle timer, ours included. */
	avr_cycle_timer_register(avr, cycles_per_step, motor_step, NULL);
	avr_cycle_timer_register(avr, cycles_per_trace, trace_step, NULL);
	avr_cycle_timer_register(avr, 1389, uart_feed, NULL);
}

/* Trap d: never call this from a cycle timer or IRQ callback; only from the main loop. */
static void do_reset(void)
{
	avr_reset(avr);
	resets++;
	ring_clear(&host_in);
	uart_xoff = 0;
	apply_traps_and_timers();
	if (opt.boot_delay > 0) {
		held = 1;
		hold_until_cycle = avr->cycle + (uint64_t)(opt.boot_delay * avr->frequency);
	}
	printf("RESET t=%.6f\n", sim_seconds());
}

/* simavr 1.6 "loads" any file and then runs garbage: check it is an AVR ELF first. */
static void check_elf(const char *path)
{
	unsigned char h[20];
	FILE *f = fopen(path, "rb");
	size_t n = f ? fread(h, 1, sizeof h, f) : 0;
	if (f)
		fclose(f);
	if (n < sizeof h || memcmp(h, "\x7f" "ELF", 4) != 0)
		die("firmware %s: not an ELF file", path);
	if ((h[18] | h[19] << 8) != 83 /* EM_AVR */)
		die("firmware %s: an ELF, but not for AVR (e_machine %d)", path, h[18] | h[19] << 8);
}

static void setup_avr(void)
{
	elf_firmware_t fw;
	memset(&fw, 0, sizeof fw);
	check_elf(opt.elf);
	if (elf_read_firmware(opt.elf, &fw) != 0 || fw.flashsize == 0)
		die("firmware %s: cannot read a program from this ELF", opt.elf);
	/* Arduino ELFs carry no .mmcu section: set the chip and clock by hand. */
	snprintf(fw.mmcu, sizeof fw.mmcu, "%s", MCU);
	fw.frequency = F_CPU_HZ;
	avr_global_logger_set(hil_logger);
	avr = avr_make_mcu_by_name(MCU);
	if (!avr)
		die("simavr has no %s core", MCU);
	avr_init(avr);
	avr->log = opt.verbose ? LOG_TRACE : LOG_WARNING;
	avr_load_firmware(avr, &fw);
	avr->frequency = F_CPU_HZ;
	avr->sleep = no_sleep;

	cycles_per_step = avr_usec_to_cycles(avr, 20);
	cycles_per_trace = (uint64_t)(opt.trace_period * avr->frequency);
	if (cycles_per_trace < cycles_per_step)
		cycles_per_trace = cycles_per_step;

	uint32_t flags = 0;
	avr_ioctl(avr, AVR_IOCTL_UART_GET_FLAGS('0'), &flags);
	flags &= ~(AVR_UART_FLAG_STDIO | AVR_UART_FLAG_POLL_SLEEP);  /* no console echo, no usleep */
	avr_ioctl(avr, AVR_IOCTL_UART_SET_FLAGS('0'), &flags);
	uart_in_irq = avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_INPUT);
	avr_irq_register_notify(avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_OUTPUT),
				uart_out_notify, NULL);
	avr_irq_register_notify(avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_OUT_XON),
				uart_xon_notify, NULL);
	avr_irq_register_notify(avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_OUT_XOFF),
				uart_xoff_notify, NULL);

	for (int i = 0; i < 4; i++) {
		pwm_pin_t *p = &pwm_pins[i];
		p->irq = avr_io_getirq(avr, AVR_IOCTL_IOPORT_GETIRQ(p->port), p->bit);
		avr_irq_register_notify(p->irq, pwm_pin_notify, p);
	}
	for (int i = 0; i < 2; i++) {
		wheel_t *w = &wheels[i];
		w->a_irq = avr_io_getirq(avr, AVR_IOCTL_IOPORT_GETIRQ(w->a_port), w->a_bit);
		w->b_irq = avr_io_getirq(avr, AVR_IOCTL_IOPORT_GETIRQ(w->b_port), w->b_bit);
	}
	/* Traps first: avr_init already reset the chip with strict level triggering on, and
	 * driving an encoder pin low in that state would start a per-cycle poll for good. */
	apply_traps_and_timers();
	for (int i = 0; i < 2; i++)
		wheel_show(&wheels[i]);
}

/* ---------------------------------------------------------------- pty */

static void setup_pty(void)
{
	int slave;
	struct termios tio;
	if (openpty(&master_fd, &slave, pty_name, NULL, NULL) < 0)
		die("openpty: %s", strerror(errno));
	/* Raw on the slave side; the settings live with the pty while the master stays open. */
	tcgetattr(slave, &tio);
	cfmakeraw(&tio);
	cfsetspeed(&tio, B115200);
	tcsetattr(slave, TCSANOW, &tio);
	/* Close our slave fd: from now on the master polls POLLHUP exactly while no client has
	 * the slave open, which is how a client's open (the Uno's DTR reset) is detected. */
	close(slave);
	fcntl(master_fd, F_SETFL, fcntl(master_fd, F_GETFL) | O_NONBLOCK);
	if (opt.link) {
		struct stat st;
		if (lstat(opt.link, &st) == 0 && S_ISLNK(st.st_mode))
			unlink(opt.link);
		if (symlink(pty_name, opt.link) < 0)
			die("symlink %s: %s", opt.link, strerror(errno));
	}
	printf("PTY %s\n", pty_name);
}

/* Poll the master: track client open/close, move bytes. timeout_ms may be 0. */
static void service_pty(int timeout_ms)
{
	struct pollfd pfd = { .fd = master_fd, .events = POLLIN };
	if (host_out.len)
		pfd.events |= POLLOUT;
	if (!client_open && timeout_ms > 0) {
		/* POLLHUP is reported whatever we ask for, so poll() would not block: sleep. */
		usleep((useconds_t)timeout_ms * 1000);
		timeout_ms = 0;
	}
	int n = poll(&pfd, 1, timeout_ms);
	if (n < 0)
		return;
	int open_now = !(pfd.revents & POLLHUP);
	if (open_now != client_open) {
		client_open = open_now;
		ring_clear(&host_out);
		printf("CLIENT %s t=%.6f\n", open_now ? "open" : "close", sim_seconds());
		if (open_now) {
			ring_clear(&host_in);
			if (opt.reset_on_open)
				reset_pending = 1;
		}
	}
	if (!client_open)
		return;
	if (pfd.revents & POLLIN) {
		uint8_t buf[4096];
		size_t room = BUF_SIZE - host_in.len;
		ssize_t r = read(master_fd, buf, room < sizeof buf ? room : sizeof buf);
		if (r > 0 && !held)
			ring_put(&host_in, buf, (size_t)r);   /* bytes sent during boot are lost */
	}
	while (host_out.len) {
		size_t chunk = host_out.len;
		if (host_out.head + chunk > BUF_SIZE)
			chunk = BUF_SIZE - host_out.head;
		ssize_t w = write(master_fd, host_out.b + host_out.head, chunk);
		if (w <= 0)
			break;
		host_out.head = (host_out.head + (size_t)w) % BUF_SIZE;
		host_out.len -= (size_t)w;
	}
}

/* ---------------------------------------------------------------- main loop */

static void on_signal(int sig) { (void)sig; stop_requested = 1; }

static void usage(FILE *f)
{
	fputs("usage: robot_hil [options] FIRMWARE.elf\n"
	      "  --link PATH          also make PATH a symlink to the pty\n"
	      "  --speed X            simulated seconds per wall second (default 1; 0 = flat out)\n"
	      "  --duration S         stop after S simulated seconds (default: run until killed)\n"
	      "  --trace FILE         CSV trace (see README for columns)\n"
	      "  --trace-period S     trace row period in simulated seconds (default 0.005)\n"
	      "  --gain RAD_S         wheel speed at full duty (default 20.95)\n"
	      "  --tau S              motor time constant (default 0.07)\n"
	      "  --deadband FRAC      duty below which the motor stalls (default 0.098 = 25/255)\n"
	      "  --cpr N              counts per wheel revolution, in --decode units (default 374)\n"
	      "  --decode 1|2|4       a count is: 1 = A rising edge, 2 = any A edge, 4 = any edge\n"
	      "  --encoder-signs L,R  encoder direction on the pins, +1 or -1 each (default 1,-1:\n"
	      "                       robot_base's LEFT/RIGHT_ENCODER_SIGN, right mounted mirrored)\n"
	      "  --boot-delay S       hold the chip in reset S seconds after a DTR reset (default 0)\n"
	      "  --no-reset-on-open   do not reset the chip when a client opens the pty\n"
	      "  --strict-lvl-trig    keep simavr's strict level triggering (slow; measuring only)\n"
	      "  --no-external        do not declare encoder pins external (false edges; measuring)\n"
	      "  --verbose            simavr log at trace level\n", f);
}

static double parse_double(const char *name, const char *s, double lo, double hi)
{
	char *end;
	errno = 0;
	double v = strtod(s, &end);
	if (errno || end == s || *end || !(v >= lo && v <= hi)) {
		fprintf(stderr, "robot_hil: --%s: expected a number in [%g, %g], got '%s'\n",
			name, lo, hi, s);
		exit(2);
	}
	return v;
}

static void parse_args(int argc, char **argv)
{
	enum { O_LINK = 256, O_SPEED, O_DURATION, O_TRACE, O_TRACE_PERIOD, O_GAIN, O_TAU,
	       O_DEADBAND, O_CPR, O_DECODE, O_SIGNS, O_BOOT, O_NORESET, O_STRICT,
	       O_NOEXT, O_VERBOSE, O_HELP };
	static const struct option longopts[] = {
		{ "link", required_argument, 0, O_LINK },
		{ "speed", required_argument, 0, O_SPEED },
		{ "duration", required_argument, 0, O_DURATION },
		{ "trace", required_argument, 0, O_TRACE },
		{ "trace-period", required_argument, 0, O_TRACE_PERIOD },
		{ "gain", required_argument, 0, O_GAIN },
		{ "tau", required_argument, 0, O_TAU },
		{ "deadband", required_argument, 0, O_DEADBAND },
		{ "cpr", required_argument, 0, O_CPR },
		{ "decode", required_argument, 0, O_DECODE },
		{ "encoder-signs", required_argument, 0, O_SIGNS },
		{ "boot-delay", required_argument, 0, O_BOOT },
		{ "no-reset-on-open", no_argument, 0, O_NORESET },
		{ "strict-lvl-trig", no_argument, 0, O_STRICT },
		{ "no-external", no_argument, 0, O_NOEXT },
		{ "verbose", no_argument, 0, O_VERBOSE },
		{ "help", no_argument, 0, O_HELP },
		{ 0, 0, 0, 0 },
	};
	int c;
	while ((c = getopt_long(argc, argv, "", longopts, NULL)) != -1) {
		switch (c) {
		case O_LINK: opt.link = optarg; break;
		case O_SPEED: opt.speed = parse_double("speed", optarg, 0, 1000); break;
		case O_DURATION: opt.duration = parse_double("duration", optarg, 0, 1e6); break;
		case O_TRACE: opt.trace = optarg; break;
		case O_TRACE_PERIOD:
			opt.trace_period = parse_double("trace-period", optarg, 1e-4, 10); break;
		case O_GAIN: opt.gain = parse_double("gain", optarg, 0, 1e4); break;
		case O_TAU: opt.tau = parse_double("tau", optarg, 1e-4, 100); break;
		case O_DEADBAND: opt.deadband = parse_double("deadband", optarg, 0, 0.99); break;
		case O_CPR: opt.cpr = parse_double("cpr", optarg, 1, 1e6); break;
		case O_DECODE:
			opt.decode = (int)parse_double("decode", optarg, 1, 4);
			if (opt.decode == 3 || strcmp(optarg, (const char[]){ (char)('0' + opt.decode), 0 })) {
				fputs("robot_hil: --decode: expected 1, 2 or 4\n", stderr);
				exit(2);
			}
			break;
		case O_SIGNS:
			if (sscanf(optarg, "%d,%d", &opt.sign[0], &opt.sign[1]) != 2
			    || abs(opt.sign[0]) != 1 || abs(opt.sign[1]) != 1) {
				fprintf(stderr, "robot_hil: --encoder-signs: expected L,R with each +1 or "
					"-1 (e.g. 1,-1), got '%s'\n", optarg);
				exit(2);
			}
			break;
		case O_BOOT: opt.boot_delay = parse_double("boot-delay", optarg, 0, 10); break;
		case O_NORESET: opt.reset_on_open = 0; break;
		case O_STRICT: opt.strict_lvl_trig = 1; break;
		case O_NOEXT: opt.no_external = 1; break;
		case O_VERBOSE: opt.verbose = 1; break;
		case O_HELP: usage(stdout); exit(0);
		default: usage(stderr); exit(2);
		}
	}
	if (optind != argc - 1) {
		usage(stderr);
		exit(2);
	}
	opt.elf = argv[optind];
	if (access(opt.elf, R_OK) != 0)
		die("firmware %s: %s", opt.elf, strerror(errno));
}

int main(int argc, char **argv)
{
	parse_args(argc, argv);
	prctl(PR_SET_PDEATHSIG, SIGTERM);   /* a test runner that dies takes us with it */
	setvbuf(stdout, NULL, _IOLBF, 0);
	signal(SIGINT, on_signal);
	signal(SIGTERM, on_signal);
	signal(SIGPIPE, SIG_IGN);

	if (opt.trace) {
		trace_fp = fopen(opt.trace, "w");
		if (!trace_fp)
			die("trace %s: %s", opt.trace, strerror(errno));
		setvbuf(trace_fp, NULL, _IOLBF, 0);   /* tests may read it while we run */
		fputs("time_s,pwm5,pwm6,pwm10,pwm11,count_left,count_right,"
		      "wheel_speed_left,wheel_speed_right,pin5,pin6,pin10,pin11,"
		      "rx_bytes,tx_bytes,client,resets\n", trace_fp);
	}
	/* simavr prints chatter ("Loaded N .text ...") on stdout: keep stdout for our protocol
	 * (first line is the PTY) by pointing it at stderr while the chip is set up. */
	fflush(stdout);
	int saved_stdout = dup(STDOUT_FILENO);
	dup2(STDERR_FILENO, STDOUT_FILENO);
	setup_avr();
	fflush(stdout);
	dup2(saved_stdout, STDOUT_FILENO);
	close(saved_stdout);
	setup_pty();

	const uint64_t slice = avr_usec_to_cycles(avr, 1000);   /* service the pty every 1 ms sim */
	const uint64_t end_cycle = opt.duration > 0 ? (uint64_t)(opt.duration * avr->frequency) : 0;
	double wall0 = now_wall(), anchor_wall = wall0;
	uint64_t anchor_cycle = avr->cycle;
	const char *why = "signal";

	while (!stop_requested) {
		if (reset_pending) {
			reset_pending = 0;
			do_reset();
		}
		if (end_cycle && avr->cycle >= end_cycle) {
			why = "duration";
			break;
		}
		uint64_t target = avr->cycle + slice;
		if (end_cycle && target > end_cycle)
			target = end_cycle;
		while (avr->cycle < target) {
			if (held) {
				/* Boot delay: the CPU is held in reset (pins high-Z, so the motors
				 * coast) while our cycle timers keep the motor model and trace going. */
				if (avr->cycle >= hold_until_cycle) {
					held = 0;
					avr_reset(avr);
					apply_traps_and_timers();
					continue;
				}
				avr_cycle_count_t next = avr_cycle_timer_process(avr);
				uint64_t until = avr->cycle + (next ? next : 1);
				if (until > hold_until_cycle)
					until = hold_until_cycle;
				if (until > target)
					until = target;
				avr->cycle = until > avr->cycle ? until : avr->cycle + 1;
				continue;
			}
			int state = avr_run(avr);
			/* A reset of the chip's own (its watchdog) drops our cycle timers as
			 * avr_reset does: the trace timer always re-arms itself, so its absence
			 * says so. Put the body back, as after a DTR reset. */
			if (!avr_cycle_timer_status(avr, trace_step, NULL)) {
				resets++;
				uart_xoff = 0;
				apply_traps_and_timers();
				printf("RESET t=%.6f watchdog\n", sim_seconds());
			}
			if (state == cpu_Done || state == cpu_Crashed) {
				printf("CPU %s t=%.6f pc=0x%04x\n", state == cpu_Done ? "done" : "crashed",
				       sim_seconds(), avr->pc);
				why = state == cpu_Done ? "cpu-done" : "cpu-crashed";
				stop_requested = 1;
				break;
			}
		}
		if (stop_requested)
			break;
		service_pty(0);
		if (opt.speed > 0) {
			/* Pace: sleep (waiting on the pty) while simulated time is ahead of wall time. */
			for (;;) {
				double wall = now_wall();
				double ahead = (double)(avr->cycle - anchor_cycle) / avr->frequency / opt.speed
					- (wall - anchor_wall);
				if (ahead < -0.020) {
					/* More than 20 ms behind (host too slow): re-anchor instead of
					 * bursting to catch up, so the client sees a slow but smooth clock. */
					lag_events++;
					anchor_wall = wall;
					anchor_cycle = avr->cycle;
					break;
				}
				if (ahead <= 0 || stop_requested)
					break;
				int ms = (int)(ahead * 1000.0);
				service_pty(ms > 5 ? 5 : (ms < 1 ? 1 : ms));
			}
		}
	}
	double wall = now_wall() - wall0;
	if (trace_fp)
		fclose(trace_fp);
	if (opt.link)
		unlink(opt.link);
	printf("EXIT reason=%s sim_s=%.6f wall_s=%.3f sim_per_wall=%.3f resets=%llu rx=%llu tx=%llu "
	       "tx_dropped=%llu lag_events=%llu simavr_warnings=%llu backlog_max=%ld,%ld\n",
	       why, sim_seconds(), wall, wall > 0 ? sim_seconds() / wall : 0.0,
	       (unsigned long long)resets, (unsigned long long)rx_bytes,
	       (unsigned long long)tx_bytes, (unsigned long long)tx_dropped,
	       (unsigned long long)lag_events, (unsigned long long)warnings,
	       wheels[0].backlog_max, wheels[1].backlog_max);
	return strcmp(why, "cpu-crashed") == 0 ? 1 : 0;
}
