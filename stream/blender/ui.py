"""The live link's panel (View3D > Sidebar > KFM): host and port, Connect / Disconnect, the
streams it hears with an armature to bind each to, a status line. A timer on Blender's main
thread applies what the link's thread read (:meth:`.scene.Session.pump`) every 20 ms; everything
it calls is guarded, so a monitor that goes away or a line that fails leaves a status line, never
a traceback, and Blender keeps working."""

import bpy

from .scene import Session

__all__ = ["register", "unregister"]

#: Seconds between two applications of what the link read (50 per second: a 120 Hz stream's keys
#: come a few per second, so a key waits at most this long).
PUMP_EVERY = 0.02

_session = Session()


def session() -> Session:
    """The one live link of this Blender session."""
    return _session


def _armature_only(_item, obj) -> bool:
    return obj.type == "ARMATURE"


def _bind(item, context) -> None:
    try:
        _session.rebind(context.scene, item.name, item.target)
    except Exception as e:  # noqa: BLE001 - a failed binding is said, not raised into Blender
        _session.errors += 1
        _session.last_error = f"binding {item.name!r}: {e}"[:200]


class KFM_StreamItem(bpy.types.PropertyGroup):
    """A stream the link hears; ``target``: the user's armature to key instead of a generated rig."""

    target: bpy.props.PointerProperty(
        type=bpy.types.Object,
        name="Armature",
        description="Key this armature (its bones found by name) instead of the rig built for the stream",
        poll=_armature_only,
        update=_bind,
    )


class KFM_Settings(bpy.types.PropertyGroup):
    host: bpy.props.StringProperty(name="Host", default="127.0.0.1", description="Where kfm monitor runs")
    port: bpy.props.IntProperty(
        name="Port", default=5572, min=1, max=65535, description="Its --events-tcp port (5572 by default)"
    )
    match_fps: bpy.props.BoolProperty(
        name="Scene rate from the stream", default=True, description="Set the scene's frame rate to the first stream's"
    )
    streams: bpy.props.CollectionProperty(type=KFM_StreamItem)


class KFM_OT_connect(bpy.types.Operator):
    """Connect to kfm monitor --events-tcp and key its committed keyframes as they come"""

    bl_idname = "kfm.connect"
    bl_label = "Connect"

    def execute(self, context):
        settings = context.scene.kfm_live_link
        _session.match_fps = settings.match_fps
        _session.connect(settings.host.strip() or "127.0.0.1", settings.port)
        if not bpy.app.timers.is_registered(_tick):
            bpy.app.timers.register(_tick, first_interval=PUMP_EVERY, persistent=True)
        return {"FINISHED"}


class KFM_OT_disconnect(bpy.types.Operator):
    """Close the connection; the rigs and their keys stay"""

    bl_idname = "kfm.disconnect"
    bl_label = "Disconnect"

    def execute(self, context):
        _session.disconnect()
        return {"FINISHED"}


class KFM_PT_live_link(bpy.types.Panel):
    bl_label = "KFM live link"
    bl_space_type = "VIEW_3D"
    bl_region_type = "UI"
    bl_category = "KFM"

    def draw(self, context):
        settings = context.scene.kfm_live_link
        layout = self.layout
        row = layout.row(align=True)
        row.prop(settings, "host")
        row.prop(settings, "port")
        layout.prop(settings, "match_fps")
        connected = _session.link is not None and _session.link.alive
        row = layout.row()
        row.operator("kfm.disconnect" if connected else "kfm.connect")
        layout.label(text=_session.status)
        for item in settings.streams:
            box = layout.box()
            box.label(text=f"{item.name}: {_session.streams.get(item.name, '')}")
            box.prop(item, "target")


def _sync_streams(scene) -> None:
    """The panel's list of streams: one item per stream the session has a rig for."""
    items = scene.kfm_live_link.streams
    have = {item.name for item in items}
    for stream in _session.rigs:
        if stream not in have:
            items.add().name = stream


def _tick():
    try:
        scene = bpy.context.scene
        if _session.pump(scene):
            _sync_streams(scene)
        for window in bpy.context.window_manager.windows:
            for area in window.screen.areas:
                if area.type in ("VIEW_3D", "TIMELINE", "DOPESHEET_EDITOR"):
                    area.tag_redraw()
    except Exception as e:  # noqa: BLE001 - the timer must go on, and Blender with it
        _session.errors += 1
        _session.last_error = str(e)[:200]
    link = _session.link
    return PUMP_EVERY if link is not None and (link.alive or link.queued) else None


CLASSES = (KFM_StreamItem, KFM_Settings, KFM_OT_connect, KFM_OT_disconnect, KFM_PT_live_link)


def register() -> None:
    for cls in CLASSES:
        bpy.utils.register_class(cls)
    bpy.types.Scene.kfm_live_link = bpy.props.PointerProperty(type=KFM_Settings)


def unregister() -> None:
    _session.disconnect()
    if bpy.app.timers.is_registered(_tick):
        bpy.app.timers.unregister(_tick)
    del bpy.types.Scene.kfm_live_link
    for cls in reversed(CLASSES):
        bpy.utils.unregister_class(cls)
