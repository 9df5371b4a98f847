#version 330 core
// Panel output with calibration (drivers/calibration.py holds the same arithmetic in numpy and the spec).
//
// For panel pixel p = (column, row), rows counted from the top of the panel:
//   1. warp:   s = H (p + 0.5) in source-image pixels (homogeneous divide), bilinear between the four
//              nearest 16-bit texels, outside the image = 0; rounded to the nearest 16-bit level.
//              H = identity reproduces the image exactly.
//   2. LUT:    the per-channel inverse response, 65536 entries of 16 bits (identity by default).
//   3. dither: to the panel's bit depth b (L = 2^b - 1 levels) with an 8x8 Bayer threshold t in 0..63:
//              q = min(L, floor((v L 64 + t 65535 + 32767) / (65535 64)))   (ordered)
//              q = floor((2 v L + 65535) / (2 65535))                        (none: round to nearest)
//   The framebuffer receives q / L.
// The program is compiled per calibration: WARP and LUT (0 or 1) are defined by the loader
// (drivers/panels.py), so an identity warp or LUT costs nothing (on llvmpipe they were 2/3 of the draw).
#ifndef WARP
#define WARP 1
#endif
#ifndef LUT
#define LUT 1
#endif
uniform usampler2DArray subframes;   // RGB16UI, one layer per resident subframe
uniform usampler2DArray lut;         // R16UI, 256 x 256 x 3: entry v of channel c at (v & 255, v >> 8, c)
uniform int slot;                    // the layer of `subframes` to show
uniform ivec2 origin;                // lower-left corner of this panel's viewport in the window
uniform ivec2 panel_size;            // (width, height) of the panel
uniform mat3 warp;                   // H: panel pixel -> source pixel (column-major, as GLSL)
uniform uint levels;                 // L = 2^bits - 1
uniform bool ordered_dither;
out vec4 colour;

// The 8x8 Bayer index of pixel p, BAYER8 of drivers/calibration.py: with a = x ^ y and b = y (mod 8), the
// bits of a and b interleaved in reverse order (a0 b0 a1 b1 a2 b2, most significant first).
uint bayer(ivec2 p) {
    uint a = uint((p.x ^ p.y) & 7), b = uint(p.y & 7);
    return ((a & 1u) << 5) | ((b & 1u) << 4) | ((a & 2u) << 2) | ((b & 2u) << 1) | ((a & 4u) >> 1) | ((b & 4u) >> 2);
}

#if WARP
vec3 texel(ivec2 at, ivec2 size) {
    if (any(lessThan(at, ivec2(0))) || any(greaterThanEqual(at, size))) return vec3(0.0);
    return vec3(texelFetch(subframes, ivec3(at, slot), 0).rgb);
}
#endif

uvec3 warped(ivec2 p) {
#if WARP
    ivec2 size = textureSize(subframes, 0).xy;
    vec3 h = warp * vec3(vec2(p) + 0.5, 1.0);
    vec2 s = h.xy / h.z - 0.5;           // texel centres at integers
    vec2 base = floor(s);
    vec2 f = s - base;
    ivec2 i = ivec2(base);
    vec3 v = mix(mix(texel(i, size), texel(i + ivec2(1, 0), size), f.x),
                 mix(texel(i + ivec2(0, 1), size), texel(i + ivec2(1, 1), size), f.x), f.y);
    return uvec3(clamp(floor(v + 0.5), 0.0, 65535.0));
#else
    return texelFetch(subframes, ivec3(p, slot), 0).rgb;
#endif
}

void main() {
    ivec2 frag = ivec2(gl_FragCoord.xy) - origin;
    ivec2 p = ivec2(frag.x, panel_size.y - 1 - frag.y);   // row 0 at the top of the panel
    uvec3 v = warped(p);
#if LUT
    v = uvec3(texelFetch(lut, ivec3(int(v.r & 255u), int(v.r >> 8), 0), 0).r,
              texelFetch(lut, ivec3(int(v.g & 255u), int(v.g >> 8), 1), 0).r,
              texelFetch(lut, ivec3(int(v.b & 255u), int(v.b >> 8), 2), 0).r);
#endif
    uvec3 q;
    if (ordered_dither) {
        uint t = bayer(p);
        q = min(uvec3(levels), (v * levels * 64u + t * 65535u + 32767u) / (65535u * 64u));
    } else {
        q = (2u * v * levels + 65535u) / (2u * 65535u);
    }
    colour = vec4(vec3(q) / float(levels), 1.0);
}
