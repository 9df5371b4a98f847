#version 330 core
// The virtual camera (hwdisplay/drivers/cameras/virtual.py): each camera sample traced through the physical
// panel planes of the rig (hwdisplay/rig.py), the product of the transmittances it crosses times the light
// behind the rear panel.
//
// A sample's ray leaves the camera centre C along R^T (x', y', 1), (x', y') its undistorted normalised image
// coordinates (OpenCV's model, inverted on the CPU with cv2.undistortPoints at the pixel corners and
// interpolated bilinearly in between). It meets panel n's plane z = z_n at P; the ideal panel's pixel there
// (pixel corners at integers) is q = P.xy / pitch_n + size_n / 2, and the physical panel shows there its own
// pixel p = M_n^-1 q (M_n the truth misplacement). Outside the panel (a bezel) nothing passes.
//
// Framebuffer pixel (x, y) is image pixel (x, y), row 0 the top row; it averages s^2 rays, one at a random
// point of each of the s x s cells of the pixel (stratified; the points are a hash of the sample and the seed).
uniform sampler2D corners;       // RG32F, (width + 1) x (height + 1): (x', y') at the pixel corners
uniform int supersample;         // s
uniform uint seed;
uniform sampler2DArray panels;   // RGB32F transmittance, layer n = panel n (front first), panel pixel rows from the top
uniform int panel_count;         // <= 8
uniform float plane_z[8];        // mm, from the front panel
uniform float pitch[8];          // mm per pixel
uniform vec2 size[8];            // (width, height) in pixels
uniform mat3 unplace[8];         // M_n^-1: ideal pixel -> panel pixel (column-major, as GLSL)
uniform mat3 to_world;           // R^T: camera -> world directions
uniform vec3 centre;             // C, mm
uniform vec3 behind;             // radiance behind the rear panel
out vec4 colour;

vec3 trace(vec2 xy) {
    vec3 d = to_world * vec3(xy, 1.0);
    vec3 light = behind;
    for (int n = 0; n < panel_count; ++n) {
        float t = (plane_z[n] - centre.z) / d.z;
        vec2 q = (centre.xy + t * d.xy) / pitch[n] + 0.5 * size[n];
        vec3 p = unplace[n] * vec3(q, 1.0);
        vec2 at = floor(p.xy / p.z);
        if (t <= 0.0 || any(lessThan(at, vec2(0.0))) || any(greaterThanEqual(at, size[n]))) {
            return vec3(0.0);
        }
        light *= texelFetch(panels, ivec3(ivec2(at), n), 0).rgb;
    }
    return light;
}

uint pcg(uint v) {
    uint state = v * 747796405u + 2891336453u;
    uint word = ((state >> ((state >> 28u) + 4u)) ^ state) * 277803737u;
    return (word >> 22u) ^ word;
}

vec2 ray(vec2 at) {  // (x', y') at image point `at`, pixel corners at integers
    vec2 base = min(floor(at), vec2(textureSize(corners, 0) - 2));
    vec2 f = at - base;
    ivec2 i = ivec2(base);
    vec2 top = mix(texelFetch(corners, i, 0).rg, texelFetch(corners, i + ivec2(1, 0), 0).rg, f.x);
    vec2 bottom = mix(texelFetch(corners, i + ivec2(0, 1), 0).rg, texelFetch(corners, i + ivec2(1, 1), 0).rg, f.x);
    return mix(top, bottom, f.y);
}

void main() {
    ivec2 pixel = ivec2(gl_FragCoord.xy);
    uint index = uint(pixel.y * (textureSize(corners, 0).x - 1) + pixel.x) * uint(supersample * supersample);
    vec3 sum = vec3(0.0);
    for (int j = 0; j < supersample; ++j) {
        for (int i = 0; i < supersample; ++i) {
            uint h = pcg(pcg(index + uint(j * supersample + i)) ^ seed);
            vec2 jitter = vec2(float(h & 65535u), float(h >> 16u)) / 65536.0;
            sum += trace(ray(vec2(pixel) + (vec2(i, j) + jitter) / float(supersample)));
        }
    }
    colour = vec4(sum / float(supersample * supersample), 1.0);
}
