"""Examples of pipelines built on the engine (not the project's stages): ``engine_demo``, four small
stages over synthetic partitions that exercise every engine feature in a few seconds."""
