#version 330
// Shading is computed in linear light and encoded to sRGB (IEC 61966-2-1) here, into an 8-bit
// target: the unorm conversion rounds to nearest, so albedo texels come back exactly.
uniform vec4 u_base_color;      // linear RGBA factor (Kd, baseColorFactor)
uniform bool u_has_texture;
uniform sampler2D u_texture;    // GL_SRGB8_ALPHA8: the sampler returns linear values
uniform bool u_shaded;          // false: albedo mode (unlit)
uniform vec3 u_specular;        // linear Ks
uniform float u_shininess;
uniform bool u_specular_enabled;
uniform vec3 u_light_position;  // eye space
uniform vec3 u_light_direction; // eye space, unit, from the model centre toward the light
uniform float u_cos_inner;
uniform float u_cos_outer;
uniform float u_ambient;
uniform float u_diffuse;

in vec3 v_position_eye;
in vec3 v_normal_eye;
in vec2 v_uv;
in vec4 v_color;

out vec4 frag_color;

vec3 encode_srgb(vec3 linear) {
    linear = clamp(linear, 0.0, 1.0);
    vec3 low = linear * 12.92;
    vec3 high = 1.055 * pow(linear, vec3(1.0 / 2.4)) - 0.055;
    return mix(low, high, step(0.0031308, linear));
}

void main() {
    vec4 albedo = u_base_color * v_color;
    if (u_has_texture) {
        albedo *= texture(u_texture, v_uv);
    }
    if (!u_shaded) {
        frag_color = vec4(encode_srgb(albedo.rgb), 1.0);
        return;
    }
    // Two-sided lighting: a back face is lit as if its normal pointed at the viewer.
    vec3 n = normalize(v_normal_eye);
    if (!gl_FrontFacing) {
        n = -n;
    }
    vec3 to_light = u_light_position - v_position_eye;
    vec3 l = normalize(to_light);
    float cos_angle = dot(-l, -u_light_direction);
    float spot = smoothstep(u_cos_outer, u_cos_inner, cos_angle);
    float n_dot_l = max(dot(n, l), 0.0);
    vec3 color = albedo.rgb * (u_ambient + u_diffuse * spot * n_dot_l);
    if (u_specular_enabled && n_dot_l > 0.0) {
        vec3 v = normalize(-v_position_eye);
        vec3 h = normalize(l + v);
        color += u_specular * spot * pow(max(dot(n, h), 0.0), max(u_shininess, 1.0));
    }
    frag_color = vec4(encode_srgb(color), 1.0);
}
