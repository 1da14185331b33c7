"""ComfyUI node classes (V1 API). Thin: validation of widget values and host services; the work is gtex_core's."""

from .camera_nodes import GTexCameraSet
from .consistency_nodes import GTexStyleConsistency
from .edit_nodes import GTexEditMask, GTexMeshTexture
from .estimate_nodes import GTexMaterialEstimate, GTexNormalEstimate
from .export_nodes import GTexExportGLB
from .material_nodes import GTexBakeViews
from .mesh_nodes import GTexLoadMesh, GTexToCoreMesh, GTexUVUnwrap
from .prompt_nodes import GTexViewPrompts
from .quality_nodes import GTexTextureQuality
from .refine_nodes import GTexHistogramMatch, GTexImg2ImgRefine, GTexRefInpaint
from .render_nodes import GTexRenderViews
from .sampler_nodes import GTexTextureSpaceSampler
from .schedule_nodes import GTexDynamicAlignSchedule

NODE_CLASS_MAPPINGS = {
    "GTexLoadMesh": GTexLoadMesh,
    "GTexUVUnwrap": GTexUVUnwrap,
    "GTexCameraSet": GTexCameraSet,
    "GTexViewPrompts": GTexViewPrompts,
    "GTexRenderViews": GTexRenderViews,
    "GTexDynamicAlignSchedule": GTexDynamicAlignSchedule,
    "GTexStyleConsistency": GTexStyleConsistency,
    "GTexTextureSpaceSampler": GTexTextureSpaceSampler,
    "GTexRefInpaint": GTexRefInpaint,
    "GTexImg2ImgRefine": GTexImg2ImgRefine,
    "GTexHistogramMatch": GTexHistogramMatch,
    "GTexExportGLB": GTexExportGLB,
    "GTexTextureQuality": GTexTextureQuality,
    "GTexToCoreMesh": GTexToCoreMesh,
    "GTexMeshTexture": GTexMeshTexture,
    "GTexEditMask": GTexEditMask,
    "GTexBakeViews": GTexBakeViews,
    "GTexMaterialEstimate": GTexMaterialEstimate,
    "GTexNormalEstimate": GTexNormalEstimate,
}

NODE_DISPLAY_NAME_MAPPINGS = {
    "GTexLoadMesh": "GenesisTex Load Mesh",
    "GTexUVUnwrap": "GenesisTex UV Unwrap",
    "GTexCameraSet": "GenesisTex Camera Set",
    "GTexViewPrompts": "GenesisTex View Prompts",
    "GTexRenderViews": "GenesisTex Render Views",
    "GTexDynamicAlignSchedule": "GenesisTex Dynamic Align Schedule",
    "GTexStyleConsistency": "GenesisTex Style Consistency",
    "GTexTextureSpaceSampler": "GenesisTex Texture-Space Sampler",
    "GTexRefInpaint": "GenesisTex Reference Inpaint",
    "GTexImg2ImgRefine": "GenesisTex Img2Img Refine",
    "GTexHistogramMatch": "GenesisTex Histogram Match",
    "GTexExportGLB": "GenesisTex Export GLB",
    "GTexTextureQuality": "GenesisTex Texture Quality",
    "GTexToCoreMesh": "GenesisTex To Core MESH",
    "GTexMeshTexture": "GenesisTex Mesh Texture",
    "GTexEditMask": "GenesisTex Edit Mask",
    "GTexBakeViews": "GenesisTex Bake Views",
    "GTexMaterialEstimate": "GenesisTex Material Estimate",
    "GTexNormalEstimate": "GenesisTex Normal Estimate",
}
