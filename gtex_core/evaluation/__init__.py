"""Evaluation of textures without network weights (and FID/KID with local Inception weights), one concern a module.

* :mod:`.coverage`: painted share of the surface, unseen areas with the view that would paint them, UV topology.
* :mod:`.seams`: colour jumps across UV chart boundaries against the colour change inside the charts.
* :mod:`.reprojection`: disagreement of views reprojected into each other through the mesh.
* :mod:`.metrics`: PSNR and SSIM on masked images; FID and KID between feature sets.
* :mod:`.inception`: the FID Inception-V3 network and the loading of its weights from a local file.
* :mod:`.oracle`: the whole pipeline on analytic oracle models, and the measures of its result.
* :mod:`.ablation`: the paper's ablations on the oracle pipeline, their tables and default meshes.
* :mod:`.report`: item measures, pictures, dataset FID/KID and the HTML/Markdown quality report.

Import the submodule you need (``from gtex_core.evaluation import coverage``); nothing is re-exported here.
"""
