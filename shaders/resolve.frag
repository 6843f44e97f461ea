#version 330
// Resolve the multisampled linear image, encode it to sRGB (IEC 61966-2-1) and flip it
// vertically, so that glReadPixels returns rows top-first as video frames and image files
// expect. Averaging the samples here, before encoding, keeps edge anti-aliasing in linear
// light, and doing it in one pass saves a full-screen blit.
uniform sampler2DMS u_linear;
uniform int u_samples;
uniform int u_height;

out vec4 frag_color;

vec3 encode_srgb(vec3 linear) {
    linear = clamp(linear, 0.0, 1.0);
    vec3 low = linear * 12.92;
    vec3 high = 1.055 * pow(linear, vec3(1.0 / 2.4)) - 0.055;
    return mix(low, high, step(0.0031308, linear));
}

void main() {
    ivec2 p = ivec2(gl_FragCoord.xy);
    p.y = u_height - 1 - p.y;
    vec3 sum = vec3(0.0);
    for (int i = 0; i < u_samples; ++i) {
        sum += texelFetch(u_linear, p, i).rgb;
    }
    frag_color = vec4(encode_srgb(sum / float(u_samples)), 1.0);
}
