#version 330 core
// The virtual observer: what an eye sees through N stacked attenuating layers, averaged over the M
// time-multiplexed subframes (Eq. 8; Eq. 6 for N > 2). Same geometry as hwdisplay/displays/dual_layer.py:
// a ray of view offset nu through target pixel (x, y) crosses layer n at (x + d_n nu_x, y + d_n nu_y)
// target pixels from the view's origin, i.e. layer pixel roundEven((x + margin + d nu + 1/2) s - 1/2)
// for a layer of s layer pixels per target pixel.
//
// Output rows: batch view j, target row y at framebuffer row j * height + y; column x.
uniform sampler2DArray layers;  // RGB32F transmittance: layer n, subframe m at depth index n * M + m
uniform int rank;               // M
uniform int layer_count;        // N <= 8
uniform float depths[8];        // d_n, target pixels per view step
uniform vec2 margin;            // (x, y) target pixels of layer beyond the view
uniform float layer_scale;      // s
uniform int height;             // target rows per view
uniform int first_view;         // flat index (row-major) of batch view 0
uniform int views_x;            // views per row of the lattice
uniform vec2 centre;            // (x, y) index of the central view, ((views - 1) / 2)
uniform vec2 eye;               // added to the view index: a fractional eye position between views
out vec4 colour;

void main() {
    ivec2 frag = ivec2(gl_FragCoord.xy);
    int j = frag.y / height;
    vec2 pixel = vec2(frag.x, frag.y - j * height);
    int flat_view = first_view + j;
    vec2 nu = vec2(flat_view % views_x, flat_view / views_x) + eye - centre;
    ivec2 size = textureSize(layers, 0).xy;
    vec3 sum = vec3(0.0);
    for (int m = 0; m < rank; ++m) {
        vec3 product = vec3(1.0);
        for (int n = 0; n < layer_count; ++n) {
            vec2 at = roundEven((pixel + margin + depths[n] * nu + 0.5) * layer_scale - 0.5);
            ivec2 texel = clamp(ivec2(at), ivec2(0), size - 1);
            product *= texelFetch(layers, ivec3(texel, n * rank + m), 0).rgb;
        }
        sum += product;
    }
    colour = vec4(sum / float(rank), 1.0);
}
