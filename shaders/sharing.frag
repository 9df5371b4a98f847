#version 330 core
// The virtual observer of an optical pixel-sharing projector (Eq. 13, hwdisplay/displays/pixel_sharing.py):
// the light of the time steps adds up; in step k target pixel p sees front pixel p / factor (upsampling u)
// times the back pixel the jumbling function h maps it to, looked up in `jumble` (any map the numpy model
// defines: tile, mirror, ...; hwdisplay.displays.pixel_sharing.back_pixel_map).
uniform sampler2DArray front;   // RGB32F transmittance, one layer per time step
uniform sampler2DArray back;
uniform isampler2D jumble;      // R32I, one texel per target pixel: the flat back pixel y * width + x it sees
uniform int steps;
uniform int factor;
out vec4 colour;

void main() {
    ivec2 p = ivec2(gl_FragCoord.xy);
    int width = textureSize(back, 0).x;
    ivec2 block = p / factor;
    int seen = texelFetch(jumble, p, 0).r;
    ivec2 tile = ivec2(seen % width, seen / width);
    vec3 sum = vec3(0.0);
    for (int k = 0; k < steps; ++k) {
        sum += texelFetch(front, ivec3(block, k), 0).rgb * texelFetch(back, ivec3(tile, k), 0).rgb;
    }
    colour = vec4(sum, 1.0);
}
