#version 460
// Context geometry (mesh_pass.cpp): one draw per primitive per eye, positions to clip space,
// normal and position to eye space for the headlight.
layout(push_constant) uniform Push {
  mat4 clip_from_mesh;
  mat4 eye_from_mesh;
} pc;
layout(location = 0) in vec3 position;
layout(location = 1) in vec3 normal;
layout(location = 2) in vec4 colour;
layout(location = 0) out vec3 eye_pos;
layout(location = 1) out vec3 eye_normal;
layout(location = 2) out vec4 base_colour;
void main() {
  gl_Position = pc.clip_from_mesh * vec4(position, 1.0);
  eye_pos = (pc.eye_from_mesh * vec4(position, 1.0)).xyz;
  eye_normal = transpose(inverse(mat3(pc.eye_from_mesh))) * normal;
  base_colour = colour;
}
