#version 330
// Specialised at compile time (see renderer/gl/draw.py): SHADED, TEXTURED, VERTEX_COLORS.
// llvmpipe runs every instruction of a shader for every fragment, so what a batch does not
// need is compiled out rather than skipped by a uniform branch.
uniform mat4 u_model_view;
uniform mat4 u_projection;

in vec3 in_position;
#ifdef SHADED
uniform mat3 u_normal_matrix;
in vec3 in_normal;
out vec3 v_position_eye;
out vec3 v_normal_eye;
#endif
#ifdef TEXTURED
uniform mat3 u_uv_transform;
in vec2 in_uv;
out vec2 v_uv;
#endif
#ifdef VERTEX_COLORS
in vec4 in_color;
out vec4 v_color;
#endif

void main() {
    vec4 eye = u_model_view * vec4(in_position, 1.0);
#ifdef SHADED
    v_position_eye = eye.xyz;
    v_normal_eye = u_normal_matrix * in_normal;
#endif
#ifdef TEXTURED
    v_uv = (u_uv_transform * vec3(in_uv, 1.0)).xy;
#endif
#ifdef VERTEX_COLORS
    v_color = in_color;
#endif
    gl_Position = u_projection * eye;
}
