/*
 * hdrled_arduino: an HDR LED backlight controller speaking hwdisplay's native protocol
 * (drivers/backlight/PROTOCOL.md) over Serial, around the plain-C protocol core.
 *
 * Arduino compiles only the sources in the sketch folder: copy the core next to this file first,
 *     make -C drivers/firmware arduino-sketch
 * (or copy ../hdrled_core.c and ../hdrled_core.h here by hand), then build and flash as usual.
 *
 * RAM: the core needs about 6 bytes per LED of HDRLED_MAX_LEDS (24.6 KB at the default 4096): use a
 * Teensy, RP2040, ESP32, SAMD or Due board, or lower HDRLED_MAX_LEDS in hdrled_core.h (an Uno has 2 KB).
 */
#include "hdrled_core.h"

#define LED_COUNT 16          /* must equal the prototype file's LED grid; the host checks it with HELLO */
#define KEEPALIVE_MS 500      /* blank when the host has been silent this long */
#define BAUD 1000000          /* ignored by USB CDC boards (Teensy, RP2040, SAMD native USB) */

/* ---- output: pick one ---------------------------------------------------------------------------- */
#define OUTPUT_ANALOGWRITE 1  /* analogWrite() on PWM pins, one LED channel per pin */
#define OUTPUT_TLC5947 2      /* daisy-chained TLC5947: 24 channels of 12 bits per chip, bit-banged */
#define OUTPUT_KIND OUTPUT_ANALOGWRITE

#if OUTPUT_KIND == OUTPUT_ANALOGWRITE
/* 8 bits on AVR. Boards with analogWriteResolution() (Teensy, RP2040, SAMD, Due) can drive up to 16:
 * set PWM_BITS and the call in setup() accordingly. */
#define PWM_BITS 8
static const uint8_t pwm_pins[] = {3, 5, 6, 9, 10, 11};
#define NUM_PWM_PINS (sizeof pwm_pins / sizeof pwm_pins[0])
#elif OUTPUT_KIND == OUTPUT_TLC5947
#define PWM_BITS 12
#define TLC_CHIPS ((LED_COUNT + 23) / 24)
#define TLC_DATA_PIN 4
#define TLC_CLOCK_PIN 5
#define TLC_LATCH_PIN 6
#define TLC_BLANK_PIN -1      /* -1: /OE tied low */
#endif

static hdrled_core core;
static uint8_t reply[256];

/* ==== set_leds(): the hook that drives the LEDs ======================================================
 * levels[i] is LED i's linear drive level, 0 (off) … 65535 (peak), row-major from the top-left LED.
 * Called at power-up (all zero), whenever a frame is shown, on BLANK and on a keep-alive timeout.
 * It runs inside hdrled_feed(): keep it short, or the serial receive buffer overflows (a bit-banged
 * TLC5947 chain is fine for a few hundred LEDs on a fast board; use hardware SPI for more). */
static void set_leds(const uint16_t *levels, uint16_t n)
{
#if OUTPUT_KIND == OUTPUT_ANALOGWRITE
    uint16_t i;
    for (i = 0; i < n && i < NUM_PWM_PINS; i++)
        analogWrite(pwm_pins[i], levels[i] >> (16 - PWM_BITS));
#elif OUTPUT_KIND == OUTPUT_TLC5947
    int ch, b;
    digitalWrite(TLC_LATCH_PIN, LOW);
    for (ch = 24 * TLC_CHIPS - 1; ch >= 0; ch--) {          /* last channel first, MSB first */
        uint16_t v = ch < n ? (uint16_t)(levels[ch] >> 4) : 0;
        for (b = 11; b >= 0; b--) {
            digitalWrite(TLC_CLOCK_PIN, LOW);
            digitalWrite(TLC_DATA_PIN, (v >> b) & 1 ? HIGH : LOW);
            digitalWrite(TLC_CLOCK_PIN, HIGH);
        }
    }
    digitalWrite(TLC_CLOCK_PIN, LOW);
    digitalWrite(TLC_LATCH_PIN, HIGH);                      /* XLAT: the new levels appear together */
    digitalWrite(TLC_LATCH_PIN, LOW);
#endif
}

static void on_show(void *ctx, const uint16_t *levels, uint16_t led_count, uint16_t seq, int event)
{
    (void)ctx;
    (void)seq;
    (void)event;
    set_leds(levels, led_count);
}

void setup()
{
#if OUTPUT_KIND == OUTPUT_ANALOGWRITE
    uint8_t i;
    for (i = 0; i < NUM_PWM_PINS; i++)
        pinMode(pwm_pins[i], OUTPUT);
    /* analogWriteResolution(PWM_BITS); */
#elif OUTPUT_KIND == OUTPUT_TLC5947
    pinMode(TLC_DATA_PIN, OUTPUT);
    pinMode(TLC_CLOCK_PIN, OUTPUT);
    pinMode(TLC_LATCH_PIN, OUTPUT);
#if TLC_BLANK_PIN >= 0
    pinMode(TLC_BLANK_PIN, OUTPUT);
    digitalWrite(TLC_BLANK_PIN, LOW);
#endif
#endif
    hdrled_init(&core, LED_COUNT, KEEPALIVE_MS);     /* power-up: blank */
    core.level_bits = PWM_BITS;                      /* reported in INFO */
    hdrled_set_callback(&core, on_show, 0);
    set_leds(hdrled_shown(&core), LED_COUNT);
    Serial.begin(BAUD);
}

void loop()
{
    uint8_t in[64];
    size_t n = 0;
    uint32_t now;
    while (n < sizeof in && Serial.available() > 0)
        in[n++] = (uint8_t)Serial.read();
    now = millis();
    if (n) {
        size_t r = hdrled_feed(&core, in, n, now, reply, sizeof reply);
        if (r)
            Serial.write(reply, r);
    } else {
        hdrled_tick(&core, now);   /* keep-alive blanking, 50 ms inter-byte timeout */
    }
}
