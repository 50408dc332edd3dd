"""Offscreen-rendering helpers shared by the embedded tabletop and the LIBERO adapter."""

from __future__ import annotations

import mujoco


def disable_slow_effects(renderer: mujoco.Renderer) -> None:
    """Shadows and reflections off: the shadow map dominates llvmpipe's frame time. `update_scene`
    resets the scene flags, so call this after every `update_scene`."""
    renderer.scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = 0
    renderer.scene.flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = 0


def close_renderer(renderer: mujoco.Renderer) -> None:
    """Close a renderer without breaking the others in this process.

    `mujoco.Renderer.close` (3.x) frees its MjrContext while whatever GL context is current stays
    current, which deletes the textures and framebuffers of the *last created* renderer instead.
    Making its own context current first avoids that.
    """
    gl = getattr(renderer, "_gl_context", None)
    try:
        if gl is not None:
            gl.make_current()
    except Exception:
        # At interpreter exit mujoco's EGL display may already be terminated, and its contexts with
        # it: forget ours so that neither this close nor a later __del__ tries to free it again.
        gl._context = None
    renderer.close()
