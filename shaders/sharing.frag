#version 330 core
// The virtual observer of an optical pixel-sharing projector (Eq. 13, hwdisplay/displays/pixel_sharing.py):
// the light of the time steps adds up; in step k target pixel p sees front pixel p / factor (upsampling u)
// times back pixel p mod panel size (the tiled jumbling function h).
uniform sampler2DArray front;   // RGB32F transmittance, one layer per time step
uniform sampler2DArray back;
uniform int steps;
uniform int factor;
out vec4 colour;

void main() {
    ivec2 p = ivec2(gl_FragCoord.xy);
    ivec2 size = textureSize(back, 0).xy;
    ivec2 block = p / factor;
    ivec2 tile = p - (p / size) * size;
    vec3 sum = vec3(0.0);
    for (int k = 0; k < steps; ++k) {
        sum += texelFetch(front, ivec3(block, k), 0).rgb * texelFetch(back, ivec3(tile, k), 0).rgb;
    }
    colour = vec4(sum, 1.0);
}
