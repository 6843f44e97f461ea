#version 330
// Vertices arrive in model space; lighting is computed in camera (eye) space.
uniform mat4 u_model_view;
uniform mat4 u_projection;
uniform mat3 u_normal_matrix;
uniform mat3 u_uv_transform;

in vec3 in_position;
in vec3 in_normal;
in vec2 in_uv;
in vec4 in_color;

out vec3 v_position_eye;
out vec3 v_normal_eye;
out vec2 v_uv;
out vec4 v_color;

void main() {
    vec4 eye = u_model_view * vec4(in_position, 1.0);
    v_position_eye = eye.xyz;
    v_normal_eye = u_normal_matrix * in_normal;
    v_uv = (u_uv_transform * vec3(in_uv, 1.0)).xy;
    v_color = in_color;
    gl_Position = u_projection * eye;
}
