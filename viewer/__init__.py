"""Preview renderer."""
