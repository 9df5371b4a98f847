# The LED backlight firmware core: a host build (the emulator builds its own, cached) and the Arduino copy step.
CC ?= gcc
CFLAGS ?= -std=c99 -Wall -Wextra -Werror -pedantic -O2

libhdrled.so: hdrled_core.c hdrled_core.h
	$(CC) $(CFLAGS) -shared -fPIC hdrled_core.c -o $@

# Arduino builds only what is in the sketch folder: copy the core there.
arduino-sketch:
	cp hdrled_core.c hdrled_core.h hdrled_arduino/

clean:
	rm -f libhdrled.so hdrled_arduino/hdrled_core.c hdrled_arduino/hdrled_core.h

.PHONY: arduino-sketch clean
