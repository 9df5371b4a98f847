/*
 * hdrled_core: the device side of the native LED backlight protocol (drivers/backlight/PROTOCOL.md).
 *
 * Plain C99, no Arduino headers, no malloc: the whole state is one struct the caller allocates
 * (statically on a board; the host emulator allocates hdrled_core_size() bytes). Feed it the bytes
 * the serial port received and the time in ms; it answers with ACK/INFO packets written into a
 * caller's buffer, and calls a callback whenever the levels it shows change (a frame shown, a
 * BLANK, a keep-alive timeout). Call hdrled_tick() every few ms for the keep-alive and the 50 ms
 * inter-byte timeout.
 *
 * Memory: 2 x 2 bytes per LED of HDRLED_MAX_LEDS plus a packet buffer of 9 + 3 + 2 x HDRLED_MAX_LEDS
 * bytes: about 24.6 KB at the protocol's maximum of 4096 LEDs. For a board with little RAM define
 * HDRLED_MAX_LEDS smaller (edit the default below, since Arduino cannot pass -D flags): a FRAME
 * longer than the buffer is then answered BAD_LENGTH rather than LED_COUNT (HELLO tells the host
 * the device's LED count before that can happen).
 */
#ifndef HDRLED_CORE_H
#define HDRLED_CORE_H

#include <stddef.h>
#include <stdint.h>

#ifdef __cplusplus
extern "C" {
#endif

#ifndef HDRLED_MAX_LEDS
#define HDRLED_MAX_LEDS 4096
#endif

#define HDRLED_VERSION 1
#define HDRLED_SYNC0 0xA5
#define HDRLED_SYNC1 0x5A
#define HDRLED_HEADER 7                                   /* sync, type, seq, N */
#define HDRLED_MAX_PAYLOAD (3 + 2 * HDRLED_MAX_LEDS)      /* a FRAME of HDRLED_MAX_LEDS */
#define HDRLED_BUF_SIZE (HDRLED_HEADER + HDRLED_MAX_PAYLOAD + 2)
#define HDRLED_INTERBYTE_MS 50u                           /* a packet stalled longer is abandoned */
#define HDRLED_ACK_SIZE (HDRLED_HEADER + 1 + 2)
#define HDRLED_INFO_SIZE (HDRLED_HEADER + 6 + 2)

/* packet types */
enum {
    HDRLED_FRAME = 0x01,
    HDRLED_LATCH = 0x02,
    HDRLED_KEEPALIVE = 0x03,
    HDRLED_BLANK = 0x04,
    HDRLED_HELLO = 0x05,
    HDRLED_ACK = 0x80,
    HDRLED_INFO = 0x81
};
#define HDRLED_FLAG_LATCH_NOW 0x01

/* ACK status */
enum {
    HDRLED_OK = 0,
    HDRLED_BAD_CRC = 1,
    HDRLED_BAD_LENGTH = 2,
    HDRLED_BAD_TYPE = 3,
    HDRLED_LED_COUNT = 4,
    HDRLED_STALE = 5
};

/* what a show callback reports */
enum {
    HDRLED_EVENT_FRAME = 0,     /* a FRAME is shown (LATCH_NOW or LATCH); seq is the FRAME's */
    HDRLED_EVENT_BLANK = 1,     /* a BLANK packet; seq is the BLANK's */
    HDRLED_EVENT_TIMEOUT = 2    /* no valid packet for keepalive_ms; seq is the last shown frame's */
};

/* counters, for hdrled_counter() */
enum {
    HDRLED_CNT_PACKETS_OK = 0,  /* packets answered OK */
    HDRLED_CNT_FRAMES_SHOWN,    /* frames that reached the LEDs */
    HDRLED_CNT_BAD_CRC,
    HDRLED_CNT_BAD_LENGTH,
    HDRLED_CNT_BAD_TYPE,
    HDRLED_CNT_LED_COUNT,
    HDRLED_CNT_STALE,
    HDRLED_CNT_ABANDONED,       /* packets abandoned after the inter-byte timeout */
    HDRLED_CNT_TIMEOUT_BLANKS,  /* keep-alive timeouts that blanked the LEDs */
    HDRLED_CNT_SKIPPED,         /* bytes skipped while scanning for a sync */
    HDRLED_CNT_REPLIES_LOST,    /* replies that did not fit the caller's reply buffer */
    HDRLED_CNT_COUNT
};

/* levels: led_count linear 16-bit levels (all zero for a blank); event: HDRLED_EVENT_* */
typedef void (*hdrled_show_fn)(void *ctx, const uint16_t *levels, uint16_t led_count, uint16_t seq, int event);

typedef struct {
    uint16_t led_count;
    uint16_t keepalive_ms;      /* 0: no keep-alive blanking */
    uint8_t level_bits;         /* reported in INFO: the resolution the LEDs are driven at (16 by default) */
    uint8_t blank;              /* 1 while the LEDs are blank (power-up, BLANK, keep-alive timeout) */
    uint8_t has_pending;        /* a FRAME is buffered, waiting for LATCH */
    uint8_t have_last_seq;      /* a FRAME has been accepted since reset */
    uint8_t alive;              /* the keep-alive timer runs (a valid packet arrived since the last timeout) */
    uint16_t last_seq;          /* seq of the last accepted FRAME */
    uint16_t pending_seq;
    uint16_t shown_seq;
    uint32_t last_byte_ms;
    uint32_t last_valid_ms;
    size_t len;                 /* bytes in buf; buf[0..1] is a sync when len >= 2 */
    uint32_t counters[HDRLED_CNT_COUNT];
    hdrled_show_fn on_show;
    void *on_show_ctx;
    uint16_t shown[HDRLED_MAX_LEDS];
    uint16_t pending[HDRLED_MAX_LEDS];
    uint8_t buf[HDRLED_BUF_SIZE];
} hdrled_core;

/* CRC-16/CCITT-FALSE: poly 0x1021, init 0xFFFF, not reflected, xorout 0 */
uint16_t hdrled_crc16(const uint8_t *data, size_t n);

/* Reset to power-up: LEDs blank, nothing buffered, no last seq, counters zero, no callback (set it after).
 * Returns 0, or -1 if led_count is 0 or above HDRLED_MAX_LEDS. */
int hdrled_init(hdrled_core *c, uint16_t led_count, uint16_t keepalive_ms);

/* Called (from hdrled_feed or hdrled_tick) whenever the shown levels change: the hook that drives the LEDs. */
void hdrled_set_callback(hdrled_core *c, hdrled_show_fn fn, void *ctx);

/* Parse n received bytes at time now_ms, apply the packets and write the replies (ACK, INFO) into
 * reply. Returns the number of reply bytes written; replies that do not fit reply_cap are dropped
 * (and counted). Runs hdrled_tick() first. */
size_t hdrled_feed(hdrled_core *c, const uint8_t *data, size_t n, uint32_t now_ms, uint8_t *reply, size_t reply_cap);

/* The timers: abandons a packet stalled for more than 50 ms, and blanks the LEDs when no valid packet
 * (one answered OK or STALE) arrived for keepalive_ms. Returns 1 if it blanked the LEDs, else 0. */
int hdrled_tick(hdrled_core *c, uint32_t now_ms);

size_t hdrled_core_size(void);
uint16_t hdrled_led_count(const hdrled_core *c);
const uint16_t *hdrled_shown(const hdrled_core *c);
uint16_t hdrled_shown_seq(const hdrled_core *c);
int hdrled_is_blank(const hdrled_core *c);
int hdrled_has_pending(const hdrled_core *c);
uint32_t hdrled_counter(const hdrled_core *c, int which);   /* HDRLED_CNT_*; 0 for an unknown one */
uint32_t hdrled_frames_shown(const hdrled_core *c);
uint32_t hdrled_bad_crc_count(const hdrled_core *c);
uint32_t hdrled_stale_count(const hdrled_core *c);

#ifdef __cplusplus
}
#endif

#endif /* HDRLED_CORE_H */
