"""Reading and writing images: PNG (sRGB-encoded, 8 or 16 bit) and OpenEXR (linear float)."""
