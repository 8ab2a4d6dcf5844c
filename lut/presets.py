"""Engine presets for ``lut export --preset``: the import settings each engine needs, as data.

Every engine reads the LUT the same way (docs/FORMATS.md, the LUT): linear values (no sRGB decode),
clamp to edge (no repeat), bilinear filtering, no mipmaps, a float format. What differs is where
those switches are, which float format the importer keeps, and where texture coordinate v = 0 is:

- Unreal and Godot put v = 0 at the image's top row, as D3D does: the file's row 0 (kappa_min)
  is at v = 0 and the snippets' coordinates are right as they are.
- Unity puts v = 0 at the bottom row (its textures follow OpenGL's origin): the file's top row
  is at v = 1, so the HLSL written for Unity flips v where it samples (``lut.writers.unity_hlsl``).

The presets default to the N.L axis (u = 0.5 N.L + 0.5), the convention of the pre-integrated
skin LUTs engines already ship (Penner & Borshukov 2011); ``raw`` keeps the LUT's own axis.
Setting names are those of Unreal Engine 5, Unity 2022 / 6 (HDRP 14+) and Godot 4.

Each preset knows its engine's length unit (``scene_scale_mm_per_unit``: Unreal 10 mm, its unit is
the centimetre; Unity and Godot 1000 mm, the metre; ``raw`` 1 mm), which ``lut export`` writes into
lut.json and the snippets (``CDRF_SCALE_MM_PER_UNIT``) unless ``--scene-scale-mm-per-unit`` says
otherwise: the snippets take curvature in 1/engine unit, as the engine's meshes give it.
"""
from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Preset:
    """One engine's import recipe.

    Attributes
    ----------
    name, title : str
    u_axis : str or None
        Default u axis (None: keep the LUT's).
    v_origin : {"top", "bottom"}
        Where the engine's texture coordinate v = 0 lies in the image.
    float_format : str
        The texture format the engine should keep.
    steps : tuple of str
        Import settings, one line each, in the engine's words.
    shader : tuple of str
        How to call the snippet in this engine.
    fit_use : str
        Where the analytic fit (no texture) is the way in.
    scene_scale_mm_per_unit : float
        Millimetres per scene unit of the engine (Unreal 10, Unity and Godot 1000, raw 1).
    unit_name : str
        That unit in words, for the notes and the snippet's header.
    """
    name: str
    title: str
    u_axis: str | None
    v_origin: str
    float_format: str
    steps: tuple
    shader: tuple
    fit_use: str
    scene_scale_mm_per_unit: float = 1.0
    unit_name: str = "mm"


PRESETS = {
    "unreal": Preset(
        name="unreal", title="Unreal Engine 5", u_axis="ndotl", v_origin="top",
        float_format="RGBA16F (Compression Settings: HDR; the importer stores EXR as 16-bit float)",
        steps=(
            "Drag lut.exr into the Content Browser; open the texture.",
            "Compression > Compression Settings: **HDR (RGBA16F, no sRGB)**.",
            "Texture > sRGB: **off** (the values are linear).",
            "Level Of Detail > Mip Gen Settings: **NoMipmaps**; Texture Group: **ColorLookupTable** "
            "(no streaming, no LOD bias).",
            "Texture > X-axis / Y-axis Tiling Method: **Clamp**; Filter: **Bi-linear**.",
        ),
        shader=(
            "In the material, add a Texture Object parameter `CdrfLut` (lut.exr) and a Custom node with inputs "
            "Tex (the texture object), N, L, V (world-space unit vectors) and Kappa (per-vertex curvature, "
            "1/cm, Unreal's unit, as the mesh gives it, e.g. from a vertex colour or UV channel; the snippet divides by "
            "10 mm per unit itself).",
            "Paste lut.hlsl into a .ush file under your project's Shaders folder and include it from the Custom "
            "node, then: `return cdrf_shade(Tex, TexSampler, N, L, V, Kappa);` (Unreal names the sampler "
            "`<input>Sampler`).",
            "The engine's Preintegrated Skin shading model reads a fixed engine texture; use a custom "
            "(Unlit or Default Lit + Custom) material to read this one.",
        ),
        fit_use="Substrate / Subsurface Profile materials, or where no texture sampler is free: the analytic fit below.",
        scene_scale_mm_per_unit=10.0, unit_name="cm (Unreal unit)",
    ),
    "unity": Preset(
        name="unity", title="Unity (URP / HDRP)", u_axis="ndotl", v_origin="bottom",
        float_format="RGBA Half (or RGBA Float), no compression",
        steps=(
            "Put lut.exr in Assets/; select it. Texture Type: **Default**, Texture Shape: **2D**.",
            "sRGB (Color Texture): **off**; Alpha Source: **None**.",
            "Advanced > Generate Mip Maps: **off**.",
            "Wrap Mode: **Clamp**; Filter Mode: **Bilinear**; Aniso Level: 0.",
            "Default (platform) > Format: **RGBA Half** (or RGBA Float); Compression: **None**.",
        ),
        shader=(
            "Unity's texture v = 0 is the bottom row of the image, so the file's top row (kappa_min) is at "
            "v = 1: the lut.hlsl written for Unity flips v where it reads the texture.",
            "Shader Graph: a Custom Function node (File mode, lut.hlsl) with inputs Texture2D, SamplerState, "
            "N, L, V (world space) and Kappa; body `Out = cdrf_shade(Lut, LutSampler, N, L, V, Kappa);`. "
            "Newer Shader Graph versions pass UnityTexture2D: use `Lut.tex` and `Lut.samplerstate`.",
        ),
        fit_use="HDRP's Subsurface Scattering material takes a Diffusion Profile, not a LUT: use the Burley "
                "parameters below; without a texture slot, the analytic fit.",
        scene_scale_mm_per_unit=1000.0, unit_name="m (Unity unit)",
    ),
    "godot": Preset(
        name="godot", title="Godot 4", u_axis="ndotl", v_origin="top",
        float_format="RGBAH (half float), uncompressed",
        steps=(
            "Put lut.exr in the project; select it, Import dock: Import As: **Texture2D**.",
            "Compress > Mode: **VRAM Uncompressed** (keeps the half-float texels).",
            "Mipmaps > Generate: **off**; Process > HDR as sRGB: **off**. Press Reimport.",
            "In the shader: `uniform sampler2D cdrf_lut : filter_linear, repeat_disable;` "
            "(no `source_color`: the values are linear).",
        ),
        shader=(
            "Godot's shading language is GLSL-like: paste the functions of lut.glsl (const floats, clamp, max, "
            "abs, dot, sqrt, exp, textureLod only) below `shader_type spatial;`; in `light()`, "
            "`DIFFUSE_LIGHT += LIGHT_COLOR / PI * ATTENUATION * cdrf_shade(cdrf_lut, NORMAL, LIGHT, VIEW, kappa);` "
            "(Godot 4's LIGHT_COLOR carries a factor pi; ALBEDO is applied after light()), with kappa passed "
            "from `vertex()` in a varying (e.g. from CUSTOM0 or COLOR). Not compiled here: check it in your "
            "Godot version.",
        ),
        fit_use="StandardMaterial3D has no slot for this LUT: use a ShaderMaterial as above, or the analytic fit.",
        scene_scale_mm_per_unit=1000.0, unit_name="m (Godot unit)",
    ),
    "raw": Preset(
        name="raw", title="any engine (raw files)", u_axis=None, v_origin="top",
        float_format="32-bit float (or 16-bit half with --half) RGB",
        steps=(
            "Load lut.exr as a linear (not sRGB) RGB float texture, no mipmaps.",
            "Sampler: bilinear filtering, clamp to edge on both axes.",
            "Keep the image's top row (EXR y = 0, kappa_min) at texture coordinate v = 0 (D3D / Vulkan / Metal "
            "convention; in OpenGL upload the rows in file order and do not flip).",
        ),
        shader=(
            "lut.glsl / lut.hlsl define `cdrf_shade(lut, N, L, V, kappa_per_unit)`: LUT(kappa, theta) times the "
            "view falloff; multiply by albedo and light colour.",
        ),
        fit_use="Where no texture can be sampled: the analytic fit below.",
        scene_scale_mm_per_unit=1.0, unit_name="mm",
    ),
}


def preset(name: str) -> Preset:
    """The preset called ``name``; ValueError listing the choices otherwise."""
    if name not in PRESETS:
        raise ValueError(f"preset: expected one of {', '.join(PRESETS)}, got {name!r}")
    return PRESETS[name]
