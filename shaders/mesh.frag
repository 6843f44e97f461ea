#version 330
// Specialised at compile time (see renderer/gl/draw.py): SHADED (else albedo mode, unlit),
// TEXTURED, VERTEX_COLORS, SPECULAR (Blinn-Phong, only for materials with Ks > 0),
// ALPHA_MASK (glTF alphaMode MASK: fragments whose alpha is below the cutoff are dropped).
// Shading is computed in linear light and encoded to sRGB (IEC 61966-2-1) here, into an 8-bit
// target: the unorm conversion rounds to nearest, so albedo texels come back exactly.
uniform vec4 u_base_color;      // linear RGBA factor (Kd, baseColorFactor)
#ifdef TEXTURED
uniform sampler2D u_texture;    // GL_SRGB8_ALPHA8: the sampler returns linear values
in vec2 v_uv;
#endif
#ifdef VERTEX_COLORS
in vec4 v_color;
#endif
#ifdef SHADED
uniform vec3 u_light_position;  // eye space
uniform vec3 u_light_direction; // eye space, unit, from the model centre toward the light
uniform float u_cos_inner;
uniform float u_cos_outer;
uniform float u_ambient;
uniform float u_diffuse;
in vec3 v_position_eye;
in vec3 v_normal_eye;
#endif
#ifdef SPECULAR
uniform vec3 u_specular;        // linear Ks
uniform float u_shininess;
#endif

#ifdef ALPHA_MASK
uniform float u_alpha_cutoff;
#endif

out vec4 frag_color;

vec3 encode_srgb(vec3 linear) {
    linear = clamp(linear, 0.0, 1.0);
    vec3 low = linear * 12.92;
    vec3 high = 1.055 * pow(linear, vec3(1.0 / 2.4)) - 0.055;
    return mix(low, high, step(0.0031308, linear));
}

void main() {
    vec4 albedo = u_base_color;
#ifdef VERTEX_COLORS
    albedo *= v_color;
#endif
#ifdef TEXTURED
    albedo *= texture(u_texture, v_uv);
#endif
#ifdef ALPHA_MASK
    if (albedo.a < u_alpha_cutoff) {
        discard;
    }
#endif
    vec3 color = albedo.rgb;
#ifdef SHADED
    // Two-sided lighting: a back face is lit as if its normal pointed at the viewer.
    vec3 n = normalize(v_normal_eye);
    if (!gl_FrontFacing) {
        n = -n;
    }
    vec3 l = normalize(u_light_position - v_position_eye);
    float spot = smoothstep(u_cos_outer, u_cos_inner, dot(l, u_light_direction));
    float n_dot_l = max(dot(n, l), 0.0);
    vec3 radiance = color * (u_ambient + u_diffuse * spot * n_dot_l);
#ifdef SPECULAR
    vec3 h = normalize(l + normalize(-v_position_eye));
    float lit = n_dot_l > 0.0 ? 1.0 : 0.0;
    radiance += u_specular * (spot * lit * pow(max(dot(n, h), 0.0), u_shininess));
#endif
    color = radiance;
#endif
    frag_color = vec4(encode_srgb(color), 1.0);
}
