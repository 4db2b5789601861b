"""The build over a scene folder: scene discovery, the resumable stages, the report, the CLI, the demo.

Modules: scene (scene folders), manifest (the resume engine), mask_stages and stages (the stages),
encoders (the text encoder of a build), report (BuildResult, the timing table), pipeline
(build_scene_index, open_built), contact_sheet, progress, cli (the `extrinsplat` command) and demo.

    from extrinsplat.build import load_scene, build_scene_index, open_built
"""

from extrinsplat.build.pipeline import (
    BuildResult,
    BuiltIndex,
    PipelineError,
    Scene,
    build_scene_index,
    load_scene,
    open_built,
)

__all__ = ["BuildResult", "BuiltIndex", "PipelineError", "Scene", "build_scene_index", "load_scene", "open_built"]
