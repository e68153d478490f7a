"""The tracker core: pure numpy, no web, asyncio or file-system imports.

Frames and units are SI and explicit; see ``quaternion`` for the rotation convention.
"""
