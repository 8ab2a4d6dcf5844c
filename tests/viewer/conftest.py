import pytest


@pytest.fixture(scope="session")
def gl():
    """One real offscreen OpenGL context (EGL; Mesa llvmpipe on a machine without a GPU)."""
    from viewer.render import create_offscreen_context

    ctx = create_offscreen_context()
    yield ctx
    ctx.release()
