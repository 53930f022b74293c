#version 330 core
// armsight's colour shader for pyrender: Lambert diffuse plus normalised Blinn-Phong specular under
// directional and point lights, one bilinear shadow-map lookup per directional light. It replaces
// pyrender's mesh.frag (metallic-roughness PBR with 9-tap PCF), which costs about 3x more per fragment on
// llvmpipe; uniform and input names are pyrender's (pyrender 0.1.45, MIT licence), so pyrender drives it
// unchanged. Spot lights, IBL and normal/occlusion/emissive maps are not used by armsight and are ignored.

struct DirectionalLight {
    vec3 color;
    float intensity;
    vec3 direction;
#ifdef DIRECTIONAL_LIGHT_SHADOWS
    sampler2D shadow_map;
    mat4 light_matrix;
#endif
};

struct PointLight {
    vec3 color;
    float intensity;
    float range;
    vec3 position;
};

struct Material {
    vec3 emissive_factor;
#ifdef USE_METALLIC_MATERIAL
    vec4 base_color_factor;
    float metallic_factor;
    float roughness_factor;
#endif
#ifdef HAS_BASE_COLOR_TEX
    sampler2D base_color_texture;
#endif
};

uniform Material material;
uniform PointLight point_lights[MAX_POINT_LIGHTS];
uniform int n_point_lights;
uniform DirectionalLight directional_lights[MAX_DIRECTIONAL_LIGHTS];
uniform int n_directional_lights;
uniform vec3 cam_pos;
uniform vec3 ambient_light;

in vec3 frag_position;
#ifdef NORMAL_LOC
in vec3 frag_normal;
#endif
#ifdef TEXCOORD_0_LOC
in vec2 uv_0;
#endif
#ifdef COLOR_0_LOC
in vec4 color_multiplier;
#endif

out vec4 frag_color;

const float PI = 3.141592653589793;

vec3 srgb_to_linear(vec3 srgb)
{
    vec3 b_less = step(vec3(0.04045), srgb);
    return mix(srgb / vec3(12.92), pow((srgb + vec3(0.055)) / vec3(1.055), vec3(2.4)), b_less);
}

float shadow_lookup(mat4 light_matrix, sampler2D shadow_map, float nl)
{
    vec4 p = light_matrix * vec4(frag_position, 1.0);
    vec3 c = p.xyz / p.w * 0.5 + 0.5;
    if (c.z > 1.0 || c.x < 0.0 || c.x > 1.0 || c.y < 0.0 || c.y > 1.0) {
        return 0.0;
    }
    float compare = c.z - max(0.002 * (1.0 - nl), 0.0003) / p.w;
    vec2 size = vec2(textureSize(shadow_map, 0));
    vec2 f = fract(c.xy * size + 0.5);
    vec2 base = floor(c.xy * size + 0.5) / size;
    vec2 t = vec2(1.0) / size;
    float lb = compare > texture(shadow_map, base).r ? 1.0 : 0.0;
    float lt = compare > texture(shadow_map, base + vec2(0.0, t.y)).r ? 1.0 : 0.0;
    float rb = compare > texture(shadow_map, base + vec2(t.x, 0.0)).r ? 1.0 : 0.0;
    float rt = compare > texture(shadow_map, base + t).r ? 1.0 : 0.0;
    return mix(mix(lb, lt, f.y), mix(rb, rt, f.y), f.x);
}

void main()
{
    vec4 base_color = vec4(1.0);
    float roughness = 1.0;
    float metallic = 0.0;
#ifdef USE_METALLIC_MATERIAL
    base_color = material.base_color_factor;
    roughness = clamp(material.roughness_factor, 0.04, 1.0);
    metallic = clamp(material.metallic_factor, 0.0, 1.0);
#endif
#ifdef HAS_BASE_COLOR_TEX
    vec4 tex = texture(material.base_color_texture, uv_0);
    base_color *= vec4(srgb_to_linear(tex.rgb), tex.a);
#endif
#ifdef COLOR_0_LOC
    base_color *= color_multiplier;
#endif
#ifdef NORMAL_LOC
    vec3 n = normalize(frag_normal);
#else
    vec3 n = normalize(cross(dFdx(frag_position), dFdy(frag_position)));
#endif
    vec3 v = normalize(cam_pos - frag_position);
    if (dot(n, v) < 0.0) {
        n = -n;  // two-sided: thin parts and planes seen from behind
    }
    vec3 c_diff = base_color.rgb * (1.0 - 0.04) * (1.0 - metallic) / PI;
    vec3 f0 = mix(vec3(0.04), base_color.rgb, metallic);
    float shininess = 2.0 / max(roughness * roughness * roughness * roughness, 1e-3) - 2.0;
    shininess = clamp(shininess, 1.0, 512.0);
    float spec_norm = (shininess + 8.0) / (8.0 * PI);
    vec3 color = vec3(0.0);

    for (int i = 0; i < n_directional_lights; i++) {
        vec3 l = normalize(-directional_lights[i].direction);
        float nl = max(dot(n, l), 0.0);
        if (nl <= 0.0) {
            continue;
        }
        vec3 h = normalize(l + v);
        vec3 radiance = directional_lights[i].intensity * directional_lights[i].color;
        vec3 res = nl * radiance * (c_diff + f0 * spec_norm * pow(max(dot(n, h), 0.0), shininess));
#ifdef DIRECTIONAL_LIGHT_SHADOWS
        res *= 1.0 - shadow_lookup(directional_lights[i].light_matrix, directional_lights[i].shadow_map, nl);
#endif
        color += res;
    }
    for (int i = 0; i < n_point_lights; i++) {
        vec3 d = point_lights[i].position - frag_position;
        float dist2 = max(dot(d, d), 1e-4);
        vec3 l = d * inversesqrt(dist2);
        float nl = max(dot(n, l), 0.0);
        vec3 h = normalize(l + v);
        vec3 radiance = point_lights[i].intensity / dist2 * point_lights[i].color;
        color += nl * radiance * (c_diff + f0 * spec_norm * pow(max(dot(n, h), 0.0), shininess));
    }
    color += base_color.rgb * ambient_light;
    frag_color = clamp(vec4(pow(color, vec3(1.0 / 2.2)), base_color.a), 0.0, 1.0);
}
