/* hdrled_core: the device side of the native LED backlight protocol. See hdrled_core.h and
 * drivers/backlight/PROTOCOL.md. */
#include "hdrled_core.h"

#include <string.h>

/* the protocol's largest payload: a FRAME of 4096 LEDs; anything longer is BAD_LENGTH */
#define PROTOCOL_MAX_PAYLOAD 8195u

uint16_t hdrled_crc16(const uint8_t *data, size_t n)
{
    uint16_t crc = 0xFFFFu;
    size_t i;
    int b;
    for (i = 0; i < n; i++) {
        crc ^= (uint16_t)((uint16_t)data[i] << 8);
        for (b = 0; b < 8; b++)
            crc = (crc & 0x8000u) ? (uint16_t)((crc << 1) ^ 0x1021u) : (uint16_t)(crc << 1);
    }
    return crc;
}

/* unsigned arithmetic throughout: the core also runs where int is 16 bits (AVR) */
static uint16_t rd16(const uint8_t *p) { return (uint16_t)(p[0] | ((unsigned)p[1] << 8)); }

static void wr16(uint8_t *p, uint16_t v)
{
    p[0] = (uint8_t)(v & 0xFFu);
    p[1] = (uint8_t)(v >> 8);
}

/* (int16)(seq - last) > 0, without relying on implementation-defined conversions */
static int seq_newer(uint16_t seq, uint16_t last)
{
    uint16_t d = (uint16_t)(seq - last);
    return d != 0 && d < 0x8000u;
}

int hdrled_init(hdrled_core *c, uint16_t led_count, uint16_t keepalive_ms)
{
    if (led_count == 0 || led_count > HDRLED_MAX_LEDS)
        return -1;
    memset(c, 0, sizeof *c);
    c->led_count = led_count;
    c->keepalive_ms = keepalive_ms;
    c->level_bits = 16;
    c->blank = 1;
    return 0;
}

void hdrled_set_callback(hdrled_core *c, hdrled_show_fn fn, void *ctx)
{
    c->on_show = fn;
    c->on_show_ctx = ctx;
}

static void notify(hdrled_core *c, uint16_t seq, int event)
{
    if (c->on_show)
        c->on_show(c->on_show_ctx, c->shown, c->led_count, seq, event);
}

static void show_blank(hdrled_core *c, uint16_t seq, int event)
{
    memset(c->shown, 0, sizeof(uint16_t) * c->led_count);
    c->blank = 1;
    notify(c, seq, event);
}

static void show(hdrled_core *c, const uint16_t *levels, uint16_t seq)
{
    if (levels != c->shown)
        memcpy(c->shown, levels, sizeof(uint16_t) * c->led_count);
    c->blank = 0;
    c->shown_seq = seq;
    c->counters[HDRLED_CNT_FRAMES_SHOWN]++;
    notify(c, seq, HDRLED_EVENT_FRAME);
}

typedef struct {
    uint8_t *out;
    size_t cap;
    size_t len;
} replies;

static void emit(hdrled_core *c, replies *r, uint8_t type, uint16_t seq, const uint8_t *payload, uint16_t n)
{
    uint8_t *p;
    if (r->cap - r->len < (size_t)HDRLED_HEADER + n + 2u) {
        c->counters[HDRLED_CNT_REPLIES_LOST]++;
        return;
    }
    p = r->out + r->len;
    p[0] = HDRLED_SYNC0;
    p[1] = HDRLED_SYNC1;
    p[2] = type;
    wr16(p + 3, seq);
    wr16(p + 5, n);
    if (n)
        memcpy(p + HDRLED_HEADER, payload, n);
    wr16(p + HDRLED_HEADER + n, hdrled_crc16(p + 2, (size_t)5 + n));
    r->len += (size_t)HDRLED_HEADER + n + 2u;
}

static void ack(hdrled_core *c, replies *r, uint16_t seq, uint8_t status)
{
    emit(c, r, HDRLED_ACK, seq, &status, 1);
}

/* Drop k bytes from the front of the buffer, then skip to the next sync (A5 5A, or a trailing A5).
 * rejected: the k bytes were not a packet (they count as skipped). */
static void discard(hdrled_core *c, size_t k, int rejected)
{
    size_t j;
    for (j = k; j < c->len; j++) {
        if (c->buf[j] == HDRLED_SYNC0 && (j + 1 == c->len || c->buf[j + 1] == HDRLED_SYNC1))
            break;
    }
    c->counters[HDRLED_CNT_SKIPPED] += (uint32_t)(rejected ? j : j - k);
    if (j < c->len)
        memmove(c->buf, c->buf + j, c->len - j);
    c->len = j < c->len ? c->len - j : 0;
}

/* A complete packet with a good CRC and a checked header (check_header): apply it and answer. */
static void handle(hdrled_core *c, replies *r, uint32_t now_ms)
{
    const uint8_t type = c->buf[2];
    const uint16_t seq = rd16(c->buf + 3);
    const uint8_t *p = c->buf + HDRLED_HEADER;
    uint8_t status = HDRLED_OK;
    uint16_t i, count;

    switch (type) {
    case HDRLED_FRAME:
        count = rd16(p + 1);
        if (count != c->led_count) {
            status = HDRLED_LED_COUNT;
            break;
        }
        if (c->have_last_seq && !seq_newer(seq, c->last_seq)) {
            status = HDRLED_STALE;
            break;
        }
        c->have_last_seq = 1;
        c->last_seq = seq;
        for (i = 0; i < count; i++)
            c->pending[i] = rd16(p + 3 + 2 * (size_t)i);
        if (p[0] & HDRLED_FLAG_LATCH_NOW) {
            c->has_pending = 0;
            show(c, c->pending, seq);
        } else {
            c->has_pending = 1;
            c->pending_seq = seq;
        }
        break;
    case HDRLED_LATCH:
        if (c->has_pending) {
            c->has_pending = 0;
            show(c, c->pending, c->pending_seq);
        }
        break;
    case HDRLED_KEEPALIVE:
        break;
    case HDRLED_HELLO:
        /* a new host session: its seqs start afresh, so forget the last accepted FRAME seq (a restarted
         * host's seq 1 is not STALE) and the previous session's buffered frame; the LEDs keep showing */
        c->have_last_seq = 0;
        c->has_pending = 0;
        break;
    default: /* HDRLED_BLANK */
        c->has_pending = 0;
        show_blank(c, seq, HDRLED_EVENT_BLANK);
        break;
    }

    switch (status) {
    case HDRLED_OK: c->counters[HDRLED_CNT_PACKETS_OK]++; break;
    case HDRLED_LED_COUNT: c->counters[HDRLED_CNT_LED_COUNT]++; break;
    case HDRLED_STALE: c->counters[HDRLED_CNT_STALE]++; break;
    default: break;
    }
    if (status == HDRLED_OK || status == HDRLED_STALE) {
        c->alive = 1;
        c->last_valid_ms = now_ms;
    }
    ack(c, r, seq, status);
    if (type == HDRLED_HELLO && status == HDRLED_OK) {
        uint8_t info[6];
        wr16(info, c->led_count);
        info[2] = c->level_bits;
        info[3] = HDRLED_VERSION;
        wr16(info + 4, c->keepalive_ms);
        emit(c, r, HDRLED_INFO, seq, info, sizeof info);
    }
}

/* Whether a packet's header is one the protocol can have, as soon as it can be told: N within the
 * buffer, 0 for the packets without payload, and for a FRAME consistent with its led_count field (read
 * once the first 3 payload bytes are in). A corrupt N is thus refused at once instead of buffering up to
 * 8 KB behind it. Returns HDRLED_OK, a BAD_* status, or -1 when more bytes are needed. */
static int check_header(const hdrled_core *c)
{
    const uint8_t type = c->buf[2];
    const uint16_t n = rd16(c->buf + 5);
    if (n > PROTOCOL_MAX_PAYLOAD || n > HDRLED_MAX_PAYLOAD)
        return HDRLED_BAD_LENGTH;
    switch (type) {
    case HDRLED_FRAME:
        if (n < 3)
            return HDRLED_BAD_LENGTH;
        if (c->len < (size_t)HDRLED_HEADER + 3u)
            return -1;
        return (uint32_t)n == 3u + 2u * (uint32_t)rd16(c->buf + HDRLED_HEADER + 1) ? HDRLED_OK
                                                                                   : HDRLED_BAD_LENGTH;
    case HDRLED_LATCH:
    case HDRLED_KEEPALIVE:
    case HDRLED_BLANK:
    case HDRLED_HELLO:
        return n == 0 ? HDRLED_OK : HDRLED_BAD_LENGTH;
    default:
        return HDRLED_BAD_TYPE;
    }
}

/* Consume every complete packet at the front of the buffer. */
static void parse(hdrled_core *c, replies *r, uint32_t now_ms)
{
    while (c->len >= HDRLED_HEADER) {
        const uint16_t seq = rd16(c->buf + 3);
        const uint16_t n = rd16(c->buf + 5);
        const int header = check_header(c);
        size_t total;
        if (header < 0)
            return;
        if (header != HDRLED_OK) {
            /* rescan the rejected packet's bytes for a sync */
            c->counters[header == HDRLED_BAD_TYPE ? HDRLED_CNT_BAD_TYPE : HDRLED_CNT_BAD_LENGTH]++;
            ack(c, r, seq, (uint8_t)header);
            discard(c, 1, 1);
            continue;
        }
        total = (size_t)HDRLED_HEADER + n + 2u;
        if (c->len < total)
            return;
        if (hdrled_crc16(c->buf + 2, (size_t)5 + n) != rd16(c->buf + HDRLED_HEADER + n)) {
            /* the seq may itself be corrupt; rescan the packet's bytes for a sync */
            c->counters[HDRLED_CNT_BAD_CRC]++;
            ack(c, r, seq, HDRLED_BAD_CRC);
            discard(c, 1, 1);
            continue;
        }
        handle(c, r, now_ms);
        discard(c, total, 0);
    }
}

int hdrled_tick(hdrled_core *c, uint32_t now_ms)
{
    if (c->len > 0 && (uint32_t)(now_ms - c->last_byte_ms) > HDRLED_INTERBYTE_MS) {
        c->counters[HDRLED_CNT_ABANDONED]++;
        c->len = 0;
    }
    if (c->keepalive_ms && c->alive && (uint32_t)(now_ms - c->last_valid_ms) >= c->keepalive_ms) {
        c->alive = 0;
        c->has_pending = 0;
        if (!c->blank) {
            c->counters[HDRLED_CNT_TIMEOUT_BLANKS]++;
            show_blank(c, c->shown_seq, HDRLED_EVENT_TIMEOUT);
            return 1;
        }
    }
    return 0;
}

size_t hdrled_feed(hdrled_core *c, const uint8_t *data, size_t n, uint32_t now_ms, uint8_t *reply, size_t reply_cap)
{
    replies r;
    size_t i;
    r.out = reply;
    r.cap = reply ? reply_cap : 0;
    r.len = 0;
    hdrled_tick(c, now_ms);
    for (i = 0; i < n; i++) {
        const uint8_t b = data[i];
        if (c->len == 0 && b != HDRLED_SYNC0) {
            c->counters[HDRLED_CNT_SKIPPED]++;
            continue;
        }
        if (c->len == 1 && b != HDRLED_SYNC1) {
            c->counters[HDRLED_CNT_SKIPPED]++;     /* the lone A5; a new A5 may start a sync */
            if (b != HDRLED_SYNC0) {
                c->counters[HDRLED_CNT_SKIPPED]++;
                c->len = 0;
            }
            continue;
        }
        c->buf[c->len++] = b;
        c->last_byte_ms = now_ms;
        if (c->len >= HDRLED_HEADER)
            parse(c, &r, now_ms);
    }
    return r.len;
}

size_t hdrled_core_size(void) { return sizeof(hdrled_core); }
uint16_t hdrled_led_count(const hdrled_core *c) { return c->led_count; }
const uint16_t *hdrled_shown(const hdrled_core *c) { return c->shown; }
uint16_t hdrled_shown_seq(const hdrled_core *c) { return c->shown_seq; }
int hdrled_is_blank(const hdrled_core *c) { return c->blank; }
int hdrled_has_pending(const hdrled_core *c) { return c->has_pending; }

uint32_t hdrled_counter(const hdrled_core *c, int which)
{
    return (which >= 0 && which < HDRLED_CNT_COUNT) ? c->counters[which] : 0u;
}

uint32_t hdrled_frames_shown(const hdrled_core *c) { return c->counters[HDRLED_CNT_FRAMES_SHOWN]; }
uint32_t hdrled_bad_crc_count(const hdrled_core *c) { return c->counters[HDRLED_CNT_BAD_CRC]; }
uint32_t hdrled_stale_count(const hdrled_core *c) { return c->counters[HDRLED_CNT_STALE]; }
