"""KFM live link: a Blender add-on that keys the monitor's committed keyframes as they are found.

``make addon`` zips this folder (and :mod:`replay.bonenames`) into ``build/kfm_live_link.zip``,
which Blender installs (Preferences > Add-ons > Install from Disk). Inside Blender it uses the
standard library and ``bpy`` alone: :mod:`.link` reads ``kfm monitor --events-tcp`` on a thread,
:mod:`.scene` builds and keys the rigs on Blender's main thread, :mod:`.ui` is the sidebar panel
(View3D > Sidebar > KFM). docs/blender.md says how to use it.
"""

bl_info = {
    "name": "KFM live link",
    "author": "keyframe-monitor contributors",
    "version": (0, 1, 0),
    "blender": (4, 2, 0),
    "location": "View3D > Sidebar > KFM",
    "description": "Keys the keyframe monitor's committed key poses on a rig as they are found",
    "category": "Animation",
}


def register() -> None:
    from . import ui  # bpy only inside Blender: the package itself imports without it

    ui.register()


def unregister() -> None:
    from . import ui

    ui.unregister()
