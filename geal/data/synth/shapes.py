"""Procedural objects of geal-synth: one builder per class, randomised proportions, named parts.

Each builder takes a numpy Generator and returns a :class:`PartBuilder`; sizes are in metres, y up,
objects standing on y = 0, their front (a screen, a door, the side a chair is sat on from, where a
laptop's user sits) facing +z. The part names are the vocabulary that :mod:`geal.data.synth.labels`
maps affordances onto.
"""
import numpy as np

from geal.data.synth.parts import PartBuilder


def _rot_z(angle):
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _rot_x(angle):
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def _rot_y(angle):
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def _key_grid(shape, name, rows, cols, x_range, z_range, y, key_size):
    """A grid of small key boxes on a horizontal plane at height y."""
    for i in range(rows):
        for j in range(cols):
            x = x_range[0] + (x_range[1] - x_range[0]) * (j + 0.5) / cols
            z = z_range[0] + (z_range[1] - z_range[0]) * (i + 0.5) / rows
            shape.box(name, key_size, (x, y + key_size[1] / 2, z))


def build_mug(rng):
    s = PartBuilder()
    radius, height, wall = rng.uniform(0.035, 0.05), rng.uniform(0.08, 0.12), rng.uniform(0.003, 0.006)
    s.tube({"outer": "body", "inner": "interior", "top": "rim", "bottom": "body", "default": "body"},
           radius, radius - wall, height, (0, height / 2 + 0.006, 0))
    s.cylinder("base", radius, 0.006, (0, 0.003, 0), split={"top": "interior"})
    major = rng.uniform(0.28, 0.38) * height
    s.torus_arc("handle", major, rng.uniform(0.005, 0.009), (radius, height / 2 + 0.006, 0),
                keep=lambda c: c[:, 0] > 0.0)  # the arc's ends meet the body wall
    return s


def build_bottle(rng):
    s = PartBuilder()
    radius, height = rng.uniform(0.03, 0.045), rng.uniform(0.14, 0.22)
    neck_r, neck_h = rng.uniform(0.3, 0.45) * radius, rng.uniform(0.04, 0.06)
    cap_h = rng.uniform(0.015, 0.025)
    s.cylinder("body", radius, height, (0, height / 2, 0))
    s.cylinder("neck", neck_r, neck_h, (0, height + neck_h / 2, 0))
    s.cylinder("cap", neck_r * 1.15, cap_h, (0, height + neck_h + cap_h / 2, 0), split={"top": "mouth"})
    return s


def build_bowl(rng):
    s = PartBuilder()
    radius, height, wall = rng.uniform(0.07, 0.11), rng.uniform(0.04, 0.07), rng.uniform(0.004, 0.008)
    s.tube({"outer": "body", "inner": "interior", "top": "rim", "default": "body"},
           radius, radius - wall, height, (0, height / 2 + 0.008, 0))
    s.cylinder("base", radius * rng.uniform(0.5, 0.8), 0.008, (0, 0.004, 0))
    s.cylinder("base_inside", radius - wall, 0.001, (0, 0.0085, 0), split={"top": "interior"})
    return s


def build_chair(rng):
    s = PartBuilder()
    width, depth, seat_y = rng.uniform(0.4, 0.55), rng.uniform(0.4, 0.5), rng.uniform(0.4, 0.5)
    thick, leg = rng.uniform(0.03, 0.06), rng.uniform(0.025, 0.045)
    back_h = rng.uniform(0.35, 0.5)
    s.box("seat", (width, thick, depth), (0, seat_y, 0), split={"top": "seat_top"})
    for x in (-1, 1):
        for z in (-1, 1):
            s.box("leg", (leg, seat_y - thick / 2, leg),
                  (x * (width / 2 - leg / 2), (seat_y - thick / 2) / 2, z * (depth / 2 - leg / 2)))
    s.box("backrest", (width, back_h, thick * 0.8), (0, seat_y + thick / 2 + back_h / 2, -depth / 2 + thick * 0.4))
    s.box("back_top", (width * 1.02, 0.04, thick), (0, seat_y + thick / 2 + back_h + 0.02, -depth / 2 + thick * 0.4))
    return s


def build_table(rng):
    s = PartBuilder()
    width, depth, height = rng.uniform(0.8, 1.4), rng.uniform(0.5, 0.8), rng.uniform(0.65, 0.78)
    thick, leg = rng.uniform(0.03, 0.06), rng.uniform(0.04, 0.07)
    s.box("top_edge", (width, thick, depth), (0, height - thick / 2, 0), split={"top": "top_surface",
                                                                              "bottom": "underside"})
    for x in (-1, 1):
        for z in (-1, 1):
            s.box("leg", (leg, height - thick, leg),
                  (x * (width / 2 - leg), (height - thick) / 2, z * (depth / 2 - leg)))
    return s


def build_knife(rng):
    s = PartBuilder()
    handle_l, blade_l = rng.uniform(0.09, 0.13), rng.uniform(0.12, 0.2)
    blade_h, handle_h = rng.uniform(0.02, 0.035), rng.uniform(0.018, 0.026)
    y = handle_h / 2
    s.box("handle", (handle_l, handle_h, rng.uniform(0.012, 0.02)), (-handle_l / 2, y, 0))
    s.box("bolster", (0.01, handle_h * 1.1, 0.016), (0.005, y, 0))
    tip_l = rng.uniform(0.2, 0.3) * blade_l
    s.box("blade", (blade_l - tip_l, blade_h, 0.002), (0.01 + (blade_l - tip_l) / 2, y, 0))
    # the tip tapers: a box rotated about z, clipped visually by its thinness
    s.box("tip", (tip_l, blade_h * 0.5, 0.002), (0.01 + blade_l - tip_l / 2, y - blade_h * 0.2, 0),
          rotation=_rot_z(-0.25))
    return s


def build_scissors(rng):
    s = PartBuilder()
    blade_l, ring_r = rng.uniform(0.07, 0.11), rng.uniform(0.015, 0.022)
    opening = rng.uniform(0.05, 0.2)
    y = 0.004
    for side in (-1, 1):
        rotation = _rot_y(side * opening)
        tip_l = 0.25 * blade_l
        s.box("blade", (blade_l - tip_l, 0.003, 0.008), rotation @ np.array([(blade_l - tip_l) / 2, y, 0]),
              rotation=rotation)
        s.box("tip", (tip_l, 0.003, 0.005), rotation @ np.array([blade_l - tip_l / 2, y, 0]), rotation=rotation)
        s.box("pivot_arm", (0.03, 0.003, 0.007), rotation @ np.array([-0.015, y, 0]), rotation=rotation)
        centre = rotation @ np.array([-0.03 - ring_r, y, side * 0.6 * ring_r])
        # ring lies flat (in the xz plane): build in xy and turn it with a rotation about x
        s.torus_arc("handle", ring_r, 0.0035, centre, keep=lambda c: np.ones(len(c), bool),
                    rotation=_rot_x(np.pi / 2))  # the ring lies flat, in the xz plane
    s.cylinder("pivot", 0.005, 0.009, (0, y, 0))
    return s


def build_bag(rng):
    s = PartBuilder()
    width, height, depth = rng.uniform(0.3, 0.45), rng.uniform(0.25, 0.4), rng.uniform(0.1, 0.18)
    s.box("body", (width, height, depth), (0, height / 2, 0), split={"top": "opening"})
    major = rng.uniform(0.22, 0.32) * width
    for z in (-0.3, 0.3):
        s.torus_arc("handle", major, 0.008, (0, height, z * depth), keep=lambda c: c[:, 1] > 0.0,
                    upper_name="handle_top", upper_from=0.75 * major)
    return s


def build_door(rng):
    s = PartBuilder()
    width, height, thick = rng.uniform(0.75, 0.95), rng.uniform(1.9, 2.1), rng.uniform(0.035, 0.05)
    s.box("panel", (width, height, thick), (0, height / 2, 0))
    frame = 0.06
    s.box("frame", (frame, height + frame, thick * 1.6), (-width / 2 - frame / 2, (height + frame) / 2, 0))
    s.box("frame", (frame, height + frame, thick * 1.6), (width / 2 + frame / 2, (height + frame) / 2, 0))
    s.box("frame", (width, frame, thick * 1.6), (0, height + frame / 2, 0))
    handle_y = rng.uniform(0.95, 1.05)
    handle_x = width / 2 - rng.uniform(0.06, 0.09)
    for side in (-1, 1):
        z = side * (thick / 2 + 0.03)
        s.cylinder("handle", 0.03, 0.008, (handle_x, handle_y, side * (thick / 2 + 0.004)), axis="z")
        s.cylinder("handle", 0.01, 0.06, (handle_x, handle_y, side * (thick / 2 + 0.015)), axis="z")
        s.capsule("handle", 0.012, rng.uniform(0.1, 0.14), (handle_x - 0.06, handle_y, z), axis="x")
        s.box("push_plate", (0.12, 0.35, 0.004), (handle_x - 0.1, handle_y + 0.3, side * (thick / 2 + 0.002)))
    return s


def build_laptop(rng):
    s = PartBuilder()
    width, depth, base_t = rng.uniform(0.3, 0.38), rng.uniform(0.2, 0.26), rng.uniform(0.012, 0.02)
    s.box("base", (width, base_t, depth), (0, base_t / 2, 0))
    _key_grid(s, "keys", 4, 10, (-0.42 * width, 0.42 * width), (-0.4 * depth, 0.1 * depth), base_t,
              (0.8 * width / 10 * 0.85, 0.003, 0.5 * depth / 4 * 0.8))
    lid_h, angle = depth * rng.uniform(0.95, 1.0), rng.uniform(0.2, 0.45)
    rotation = _rot_x(-angle)  # leans back, away from the user (who sits at +z)
    hinge = np.array([0, base_t, -depth / 2])
    s.box("lid", (width, lid_h, 0.007), hinge + rotation @ np.array([0, lid_h / 2, -0.0035]), rotation=rotation)
    s.box("screen", (0.92 * width, 0.85 * lid_h, 0.002),
          hinge + rotation @ np.array([0, lid_h * 0.48, 0.001]), rotation=rotation)
    s.box("lid_edge", (width, 0.012, 0.009), hinge + rotation @ np.array([0, lid_h, -0.0035]), rotation=rotation)
    return s


def build_hat(rng):
    s = PartBuilder()
    crown_r, crown_h = rng.uniform(0.08, 0.1), rng.uniform(0.08, 0.14)
    brim_w = rng.uniform(0.03, 0.07)
    s.cylinder("crown", crown_r, crown_h, (0, crown_h / 2 + 0.004, 0))
    s.tube({"default": "brim"}, crown_r + brim_w, crown_r, 0.004, (0, 0.002, 0))
    s.tube({"default": "band"}, crown_r * 1.01, crown_r * 0.99, 0.02, (0, 0.016, 0))
    return s


def build_earphone(rng):
    s = PartBuilder()
    half_w, band_r = rng.uniform(0.08, 0.1), rng.uniform(0.015, 0.02)
    cup_r, cup_t = rng.uniform(0.035, 0.05), rng.uniform(0.02, 0.035)
    s.torus_arc("headband", half_w, band_r * 0.4, (0, 0.1, 0), keep=lambda c: c[:, 1] > -0.2 * half_w)
    for side in (-1, 1):
        x = side * (half_w - cup_t / 2)
        s.cylinder("ear_cup", cup_r, cup_t, (x, 0.1 - 0.3 * half_w, 0), axis="x")
        s.cylinder("cup_shell", cup_r * 0.8, cup_t * 0.6, (x + side * cup_t * 0.7, 0.1 - 0.3 * half_w, 0), axis="x")
    return s


def build_faucet(rng):
    s = PartBuilder()
    base_r, column_h = rng.uniform(0.025, 0.035), rng.uniform(0.12, 0.22)
    spout_l, pipe_r = rng.uniform(0.1, 0.18), rng.uniform(0.01, 0.015)
    s.cylinder("base", base_r, 0.02, (0, 0.01, 0))
    s.cylinder("column", pipe_r, column_h, (0, 0.02 + column_h / 2, 0))
    s.capsule("spout", pipe_r, spout_l, (0, 0.02 + column_h, spout_l / 2), axis="z")
    s.cylinder("nozzle", pipe_r * 1.2, 0.02, (0, 0.01 + column_h, spout_l))
    lever_l = rng.uniform(0.06, 0.09)
    s.cylinder("lever", pipe_r * 0.9, 0.02, (0, 0.02 + column_h + pipe_r + 0.008, 0))
    s.box("lever", (0.015, 0.012, lever_l), (0, 0.02 + column_h + pipe_r + 0.018, -lever_l / 2 + 0.01),
          rotation=_rot_x(-0.3))
    return s


def build_display(rng):
    s = PartBuilder()
    width, height, thick = rng.uniform(0.45, 0.7), rng.uniform(0.28, 0.42), rng.uniform(0.02, 0.05)
    stand_h = rng.uniform(0.08, 0.15)
    centre_y = stand_h + height / 2
    s.box("frame", (width, height, thick), (0, centre_y, 0))
    s.box("screen", (width * 0.94, height * 0.9, 0.003), (0, centre_y, thick / 2 + 0.0015))
    s.box("stand", (0.05, stand_h + 0.05, 0.03), (0, (stand_h + 0.05) / 2, -thick / 2 - 0.015))
    s.box("foot", (width * rng.uniform(0.3, 0.5), 0.015, 0.18), (0, 0.0075, 0))
    return s


def build_vase(rng):
    s = PartBuilder()
    radius, height = rng.uniform(0.06, 0.09), rng.uniform(0.15, 0.25)
    neck_r, neck_h, wall = radius * rng.uniform(0.4, 0.6), rng.uniform(0.05, 0.09), 0.004
    names = {"outer": "body", "inner": "interior", "top": "shoulder", "bottom": "body", "default": "body"}
    s.tube(names, radius, radius - wall, height, (0, height / 2 + 0.008, 0))
    s.tube({"default": "shoulder", "bottom": "interior"}, radius, neck_r - wall, 0.008, (0, height + 0.004, 0))
    s.tube({"outer": "neck", "inner": "interior", "top": "rim", "default": "neck"},
           neck_r, neck_r - wall, neck_h, (0, height + 0.008 + neck_h / 2, 0))
    lip_h = rng.uniform(0.01, 0.016)  # a flared lip: where a vase pours from
    s.tube({"default": "rim"}, neck_r * 1.25, neck_r - wall, lip_h, (0, height + 0.008 + neck_h + lip_h / 2, 0))
    s.cylinder("base", radius * 0.9, 0.008, (0, 0.004, 0), split={"top": "interior"})
    return s


def build_trashcan(rng):
    s = PartBuilder()
    radius, height, wall = rng.uniform(0.12, 0.18), rng.uniform(0.3, 0.45), 0.006
    s.tube({"outer": "body", "inner": "interior", "top": "rim", "default": "body"},
           radius, radius - wall, height, (0, height / 2 + 0.01, 0))
    s.cylinder("base", radius, 0.01, (0, 0.005, 0), split={"top": "interior"})
    s.tube({"default": "rim"}, radius * 1.04, radius - wall, 0.025, (0, height - 0.0125 + 0.01, 0))
    lid_lift = rng.uniform(0.0, 0.012)  # closed or just ajar
    s.cylinder("lid", radius * 1.03, 0.015, (0, height + 0.01 + 0.0075 + lid_lift, 0))
    s.box("pedal", (0.08, 0.012, 0.06), (0, 0.02, radius + 0.03))
    return s


def build_bed(rng):
    s = PartBuilder()
    width, length = rng.uniform(0.9, 1.8), rng.uniform(1.9, 2.1)
    frame_y, mattress_t = rng.uniform(0.25, 0.35), rng.uniform(0.15, 0.25)
    s.box("frame", (width + 0.06, 0.08, length + 0.06), (0, frame_y - 0.04, 0))
    s.box("mattress_side", (width, mattress_t, length), (0, frame_y + mattress_t / 2, 0),
          split={"top": "mattress_top", "bottom": "mattress_bottom"})
    head_h = rng.uniform(0.4, 0.7)
    s.box("headboard", (width + 0.06, frame_y + head_h, 0.05), (0, (frame_y + head_h) / 2, -length / 2 - 0.055))
    for x in (-1, 1):
        for z in (-1, 1):
            s.box("leg", (0.06, frame_y - 0.08, 0.06), (x * width / 2, (frame_y - 0.08) / 2, z * length / 2))
    return s


def build_microwave(rng):
    s = PartBuilder()
    width, height, depth = rng.uniform(0.45, 0.55), rng.uniform(0.26, 0.32), rng.uniform(0.33, 0.4)
    wall = 0.01
    panel_w = rng.uniform(0.22, 0.28) * width
    cavity_w = width - panel_w - 2 * wall
    s.box("casing", (width, wall, depth), (0, height - wall / 2, 0))
    s.box("casing", (width, wall, depth), (0, wall / 2, 0))
    s.box("casing", (wall, height, depth), (-width / 2 + wall / 2, height / 2, 0))
    s.box("casing", (wall, height, depth), (width / 2 - wall / 2, height / 2, 0))
    s.box("casing", (width, height, wall), (0, height / 2, -depth / 2 + wall / 2))
    s.box("cavity", (cavity_w, 0.004, depth - 2 * wall), (-width / 2 + wall + cavity_w / 2, wall + 0.002, 0))
    s.box("cavity", (wall, height - 2 * wall, depth - 2 * wall),
          (-width / 2 + wall + cavity_w + wall / 2, height / 2, 0))
    s.box("door", (cavity_w + wall, height - 0.01, 0.015), (-width / 2 + (cavity_w + wall) / 2, height / 2,
                                                            depth / 2 + 0.0075))
    s.box("door_handle", (0.02, height * 0.6, 0.025), (-width / 2 + cavity_w - 0.01, height / 2, depth / 2 + 0.027))
    panel_x = width / 2 - panel_w / 2
    s.box("panel", (panel_w, height, 0.01), (panel_x, height / 2, depth / 2 + 0.005))
    for row in range(4):
        for col in range(3):
            s.box("buttons", (panel_w * 0.2, height * 0.07, 0.008),
                  (panel_x + (col - 1) * panel_w * 0.28, height * (0.25 + 0.12 * row), depth / 2 + 0.014))
    return s


def build_keyboard(rng):
    s = PartBuilder()
    width, depth = rng.uniform(0.36, 0.46), rng.uniform(0.12, 0.16)
    s.box("base", (width, 0.02, depth), (0, 0.01, 0))
    rows, cols = 5, int(rng.integers(12, 16))
    key = (0.85 * width / cols, 0.008, 0.8 * depth / rows)
    _key_grid(s, "keys", rows, cols, (-0.47 * width, 0.47 * width), (-0.45 * depth, 0.45 * depth), 0.02, key)
    return s


def _cabinet(s, width, height, depth, wall, shelves):
    """An open-front box (casing) with shelves inside; its inner surfaces are the "interior"."""
    s.box("casing", (width, wall, depth), (0, height - wall / 2, 0), split={"bottom": "interior"})
    s.box("casing", (width, wall, depth), (0, wall / 2, 0), split={"top": "interior"})
    for side in (-1, 1):
        s.box("casing", (wall, height, depth), (side * (width / 2 - wall / 2), height / 2, 0))
    s.box("casing", (width, height, wall), (0, height / 2, -depth / 2 + wall / 2))
    for k in range(shelves):
        y = height * (k + 1) / (shelves + 1)
        s.box("interior", (width - 2 * wall, 0.012, depth - 2 * wall), (0, y, 0))


def build_dishwasher(rng):
    s = PartBuilder()
    width, height, depth = rng.uniform(0.55, 0.62), rng.uniform(0.8, 0.88), rng.uniform(0.55, 0.62)
    _cabinet(s, width, height, depth, 0.02, shelves=2)
    panel_h = rng.uniform(0.08, 0.12)
    s.box("door", (width, height - panel_h, 0.03), (0, (height - panel_h) / 2, depth / 2 + 0.015))
    s.box("control_panel", (width, panel_h, 0.03), (0, height - panel_h / 2, depth / 2 + 0.015))
    s.box("door_handle", (width * 0.6, 0.025, 0.03), (0, height - panel_h - 0.04, depth / 2 + 0.045))
    return s


def build_refrigerator(rng):
    s = PartBuilder()
    width, height, depth = rng.uniform(0.6, 0.8), rng.uniform(1.6, 1.9), rng.uniform(0.6, 0.7)
    _cabinet(s, width, height, depth, 0.03, shelves=int(rng.integers(3, 5)))
    split_y = height * rng.uniform(0.3, 0.4)  # freezer door below, fridge door above
    for bottom, top in ((0.0, split_y), (split_y, height)):
        s.box("door", (width, top - bottom - 0.01, 0.05), (0, (top + bottom) / 2, depth / 2 + 0.025))
        handle_h = min(0.3, (top - bottom) * 0.5)
        s.box("door_handle", (0.025, handle_h, 0.04),
              (width / 2 - 0.06, bottom + (top - bottom) * (0.75 if bottom == 0.0 else 0.25), depth / 2 + 0.07))
    return s


def build_storagefurniture(rng):
    s = PartBuilder()
    width, height, depth = rng.uniform(0.5, 1.0), rng.uniform(0.6, 1.2), rng.uniform(0.4, 0.55)
    drawers = int(rng.integers(2, 5))
    _cabinet(s, width, height, depth, 0.02, shelves=drawers - 1)
    for k in range(drawers):
        centre_y = height * (k + 0.5) / drawers
        s.box("drawer_front", (width - 0.01, height / drawers - 0.01, 0.02), (0, centre_y, depth / 2 + 0.01))
        s.box("drawer_handle", (width * 0.25, 0.02, 0.03), (0, centre_y, depth / 2 + 0.035))
    return s


def build_clock(rng):
    s = PartBuilder()
    radius, thick = rng.uniform(0.12, 0.2), rng.uniform(0.03, 0.06)
    # a wall clock facing +z, centre above the floor at its radius
    s.cylinder("case", radius, thick, (0, radius, 0), axis="z", split={"top": "dial"}, sections=32)
    s.tube({"default": "case"}, radius * 1.06, radius, thick * 1.2, (0, radius, 0), axis="z")
    s.box("hands", (0.006, radius * 0.7, 0.004), (0, radius + radius * 0.3, thick / 2 + 0.003),
          rotation=_rot_z(rng.uniform(-np.pi, np.pi)))
    s.box("hands", (0.008, radius * 0.5, 0.004), (0, radius + radius * 0.2, thick / 2 + 0.006),
          rotation=_rot_z(rng.uniform(-np.pi, np.pi)))
    return s


BUILDERS = {
    "mug": build_mug, "bottle": build_bottle, "bowl": build_bowl, "chair": build_chair,
    "table": build_table, "knife": build_knife, "scissors": build_scissors, "bag": build_bag,
    "door": build_door, "laptop": build_laptop, "hat": build_hat, "earphone": build_earphone,
    "faucet": build_faucet, "display": build_display, "vase": build_vase, "trashcan": build_trashcan,
    "bed": build_bed, "microwave": build_microwave, "keyboard": build_keyboard,
    "dishwasher": build_dishwasher, "refrigerator": build_refrigerator,
    "storagefurniture": build_storagefurniture, "clock": build_clock,
}
