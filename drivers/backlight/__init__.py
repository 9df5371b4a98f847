"""LED backlight: protocols, transports, driver, emulator."""
