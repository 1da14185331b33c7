"""Browser tests: the real ComfyUI server and frontend in headless Chromium."""
