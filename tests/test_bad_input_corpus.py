"""Issue 16's held-out style corpus of hostile and mistaken inputs, generated from a table.

Every case runs one real ``grasplib`` command against a copy of a small indexed library and must give:
its documented exit code (2 usage, 5 data; grasplib.errors), exactly one line on stderr with the words the
case names and no traceback, no hang (FIFOs and devices are refused before they are opened), and a library
whose every file hashes as before. The few inputs that must be *accepted* (a UTF-8 BOM) are at the end.
"""
from __future__ import annotations

import hashlib
import json
import os
import shutil
import struct
from pathlib import Path

import numpy as np
import pytest
from test_ingest_bad import BAD, _generate

from grasplib.cli import main
from grasplib.errors import EXIT_DATA, EXIT_USAGE

USAGE, DATA = EXIT_USAGE, EXIT_DATA

OBJ = {"name": '"scene"', "file": '"gen/scene.obj"', "units": '"m"'}
GRASP = {"object": '"scene"', "capture": '"gen/scene.json"'}


def _digest(root: Path) -> dict:
    return {str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(root.rglob("*")) if p.is_file()}


class Work:
    """One case's folder: a copy of the corpus data (d) and of the library (lib)."""

    def __init__(self, d: Path, lib: Path):
        self.d, self.lib = d, lib

    def ingest(self, manifest: Path, *extra) -> list:
        return ["ingest", str(manifest), "--library", str(self.lib), "--no-progress", *extra]

    def manifest(self, obj=None, grasp=None, top: str = "", extra: str = "", name="m.toml") -> list:
        """A manifest from the good one with raw-TOML overrides (None deletes a key)."""
        o, g = dict(OBJ), dict(GRASP)
        for src, dst in ((obj or {}, o), (grasp or {}, g)):
            for k, v in src.items():
                if v is None:
                    dst.pop(k, None)
                else:
                    dst[k] = v
        text = top + "\n[[objects]]\n" + "".join(f"{k} = {v}\n" for k, v in o.items())
        text += extra + "\n[[grasps]]\n" + "".join(f"{k} = {v}\n" for k, v in g.items())
        p = self.d / name
        p.write_text(text, encoding="utf-8")
        return self.ingest(p)

    def capture_doc(self) -> dict:
        return json.loads((self.d / "gen" / "scene.json").read_text())

    def capture(self, text: str | bytes, name="c.json") -> list:
        p = self.d / name
        p.write_bytes(text if isinstance(text, bytes) else text.encode("utf-8"))
        return self.manifest(grasp={"capture": json.dumps(name)})

    def capture_edit(self, fn) -> list:
        doc = self.capture_doc()
        out = fn(doc)
        return self.capture(json.dumps(doc) if out is None else out)

    def mesh(self, data: bytes | str, name: str, units='"m"') -> list:
        p = self.d / name
        p.write_bytes(data if isinstance(data, bytes) else data.encode())
        return self.manifest(obj={"file": json.dumps(name), "units": units})

    def fifo(self, name: str) -> Path:
        p = self.d / name
        os.mkfifo(p)
        return p

    def link(self, name: str, target: str) -> Path:
        p = self.d / name
        os.symlink(target, p)
        return p

    def query(self, *extra, mesh=None) -> list:
        return ["query", str(mesh or self.d / "gen" / "scene.obj"), "--units", "m", "--library", str(self.lib),
                "--out", str(self.d / "out"), "--no-render", *extra]


def _deep_json(n: int) -> str:
    return "[" * n + "]" * n


def _box_obj(size: float) -> str:
    v = np.array([[x, y, z] for x in (0, size) for y in (0, size * 0.6) for z in (0, size * 0.4)])
    f = [(1, 3, 2), (2, 3, 4), (5, 6, 7), (6, 8, 7), (1, 2, 5), (2, 6, 5), (3, 7, 4), (4, 7, 8), (1, 5, 3),
         (3, 5, 7), (2, 4, 6), (4, 8, 6)]
    return "".join(f"v {a:.9g} {b:.9g} {c:.9g}\n" for a, b, c in v) + "".join(f"f {a} {b} {c}\n" for a, b, c in f)


def _stl(n_declared: int, n_real: int) -> bytes:
    tri = struct.pack("<12fH", *([0.0] * 3 + [0, 0, 0] + [0.05, 0, 0] + [0, 0.05, 0]), 0)
    return b"\0" * 80 + struct.pack("<I", n_declared) + tri * n_real


def _set_angle(value):
    def fn(doc):
        k = next(iter(doc["frames"][0]["joints"]))
        text = json.dumps(doc)
        return text.replace(f'"{k}": {json.dumps(doc["frames"][0]["joints"][k])}', f'"{k}": {value}', 1)
    return fn


def _bvh(w: Work, text: str) -> list:
    (w.d / "x.bvh").write_text(text)
    return w.manifest(obj={"name": '"box"', "file": '"box.obj"'},
                      grasp={"object": '"box"', "capture": '"x.bvh"', "mapping": '"simple_map.toml"'})


GOOD_BVH = (BAD / "good_small.bvh").read_text()


def _deep_bvh(n: int) -> str:
    head = "HIERARCHY\nROOT RightHand\n{\n OFFSET 0 0 0\n CHANNELS 6 Xposition Yposition Zposition Zrotation " \
           "Xrotation Yrotation\n"
    body = "".join(f"JOINT j{i}\n{{\n OFFSET 0 0 1\n CHANNELS 1 Zrotation\n" for i in range(n))
    return head + body + "}\n" * (n + 1) + "MOTION\nFrames: 1\nFrame Time: 0.04\n" + " ".join(["0"] * (6 + n)) + "\n"


def _region_case(sel: str):
    return lambda w: w.manifest(extra=f'\n[[regions]]\nobject = "scene"\nname = "grip"\nselector = {sel}\n',
                                grasp={"region": '"grip"'})


# id -> (exit code, words the one line must contain ("a|b" = either), setup(w) -> argv)
CASES = {
    # --- manifests: numbers, booleans, text -------------------------------------------------------------
    "toml_deep_nesting": (DATA, ["nested|recursion|TOML"], lambda w: w.manifest(top="x = " + _deep_json(3000))),
    "toml_5000_digit_int": (DATA, ["absurd|digits"], lambda w: w.manifest(obj={"mass": "1" * 5000})),
    "toml_401_digit_int": (DATA, ["absurd|digits"], lambda w: w.manifest(obj={"mass": "9" * 401})),
    "mass_inf": (DATA, ["mass", "finite"], lambda w: w.manifest(obj={"mass": "inf"})),
    "mass_nan": (DATA, ["mass", "finite"], lambda w: w.manifest(obj={"mass": "nan"})),
    "mass_negative": (DATA, ["mass"], lambda w: w.manifest(obj={"mass": "-1.0"})),
    "mass_zero": (DATA, ["mass"], lambda w: w.manifest(obj={"mass": "0"})),
    "mass_bool": (DATA, ["mass"], lambda w: w.manifest(obj={"mass": "true"})),
    "mass_string": (DATA, ["mass"], lambda w: w.manifest(obj={"mass": '"heavy"'})),
    "mass_huge": (DATA, ["absurd|digits"], lambda w: w.manifest(obj={"mass": "1" + "0" * 30})),
    "units_word": (DATA, ["units"], lambda w: w.manifest(obj={"units": '"meters"'})),
    "units_upper": (DATA, ["units"], lambda w: w.manifest(obj={"units": '"M"'})),
    "units_bool": (DATA, ["units"], lambda w: w.manifest(obj={"units": "true"})),
    "name_nul": (DATA, ["NUL"], lambda w: w.manifest(obj={"name": '"sce\\u0000ne"'}, grasp={"object": '"sce\\u0000ne"'})),
    "name_control": (DATA, ["control character"], lambda w: w.manifest(obj={"name": '"a\\u0007b"'},
                                                                         grasp={"object": '"a\\u0007b"'})),
    "name_newline": (DATA, ["control character"], lambda w: w.manifest(obj={"name": '"a\\nb"'},
                                                                         grasp={"object": '"a\\nb"'})),
    "name_surrogate_escape": (DATA, ["TOML"], lambda w: w.manifest(obj={"name": '"\\ud800"'})),
    "name_empty": (DATA, ["name"], lambda w: w.manifest(obj={"name": '""'}, grasp={"object": '""'})),
    "name_too_long": (DATA, ["characters long"], lambda w: w.manifest(obj={"name": '"' + "n" * 5000 + '"'},
                                                                      grasp={"object": '"' + "n" * 5000 + '"'})),
    "name_list": (DATA, ["name"], lambda w: w.manifest(obj={"name": '["a"]'})),
    "toml_duplicate_key": (DATA, ["TOML"], lambda w: w.manifest(obj={"name": '"scene"\nname = "other"'})),
    "toml_unknown_top_key": (DATA, ["unknown key|key"], lambda w: w.manifest(top='bogus = 1\n')),
    "frame_bool": (DATA, ["frame"], lambda w: w.manifest(grasp={"frame": "true"})),
    "frame_float": (DATA, ["frame"], lambda w: w.manifest(grasp={"frame": "1.5"})),
    "frame_huge": (DATA, ["absurd|digits"], lambda w: w.manifest(grasp={"frame": "9" * 30})),
    "frame_out_of_range": (DATA, ["frame"], lambda w: w.manifest(grasp={"frame": "99"})),
    "time_inf": (DATA, ["finite|time"], lambda w: w.manifest(grasp={"time": "inf"})),
    "time_nan": (DATA, ["finite|time"], lambda w: w.manifest(grasp={"time": "nan"})),
    "time_and_frame": (DATA, ["frame or time"], lambda w: w.manifest(grasp={"time": "0.0", "frame": "0"})),
    "labels_numbers": (DATA, ["labels"], lambda w: w.manifest(grasp={"labels": "[1, 2]"})),
    "labels_nul": (DATA, ["NUL"], lambda w: w.manifest(grasp={"labels": '["a\\u0000"]'})),
    "contacts_string": (DATA, ["contacts"], lambda w: w.manifest(grasp={"contacts": '"some"'})),
    "contacts_repeated": (DATA, ["twice"], lambda w: w.manifest(grasp={"contacts": '["a", "a", "b"]'})),
    "triangle_repeated": (DATA, ["triangle"], lambda w: w.manifest(grasp={"triangle": '["a", "a", "b"]'})),
    "triangle_short": (DATA, ["triangle"], lambda w: w.manifest(grasp={"triangle": '["a", "b"]'})),
    "object_pose_word": (DATA, ["object_pose"], lambda w: w.manifest(grasp={"object_pose": '"maybe"'})),
    "unknown_object_ref": (DATA, ["unknown object"], lambda w: w.manifest(grasp={"object": '"scne"'})),
    "format_unknown": (DATA, ["format"], lambda w: w.manifest(grasp={"format": '"fbx"'})),
    "angle_units_on_json": (DATA, ["angle_units"], lambda w: w.manifest(grasp={"angle_units": '"deg"'})),
    "region_radius_bool": (DATA, ["radius"], lambda w: w.manifest(
        grasp={"region": '{ name = "grip", near_contacts = { radius = true } }'})),
    "region_radius_negative": (DATA, ["radius"], lambda w: w.manifest(
        grasp={"region": '{ name = "grip", near_contacts = { radius = -0.01 } }'})),
    "region_sphere_radius_bool": (DATA, ["radius"], _region_case('{ sphere = { center = [0, 0, 0], radius = true } }')),
    "region_center_bool": (DATA, ["center"], _region_case('{ sphere = { center = [true, 0, 0], radius = 0.1 } }')),
    "region_box_inf": (DATA, ["finite"], _region_case('{ box = { min = [-inf, 0, 0], max = [1, 1, 1] } }')),
    "region_two_kinds": (DATA, ["exactly one"], _region_case('{ box = {}, sphere = {} }')),
    "region_kind_unknown": (DATA, ["unknown selector"], _region_case('{ cube = {} }')),
    "region_whole_reserved": (DATA, ["reserved"], lambda w: w.manifest(
        extra='\n[[regions]]\nobject = "scene"\nname = "whole"\nselector = { faces = [0] }\n')),
    # --- manifests: path policy and references ----------------------------------------------------------
    "mesh_outside_folder": (DATA, ["outside the manifest"], lambda w: (
        (w.d.parent / "outside.obj").write_text(_box_obj(0.08)), w.manifest(obj={"file": '"../outside.obj"'}))[1]),
    "mesh_absolute_path": (DATA, ["outside the manifest"], lambda w: (
        (w.d.parent / "abs.obj").write_text(_box_obj(0.08)),
        w.manifest(obj={"file": json.dumps(str(w.d.parent / "abs.obj"))}))[1]),
    "mesh_root_outside": (DATA, ["outside the manifest"], lambda w: w.manifest(top='[dataset]\nmesh_root = "../.."\n')),
    "capture_outside_folder": (DATA, ["outside the manifest"], lambda w: (
        shutil.copy(w.d / "gen" / "scene.json", w.d.parent / "c.json"),
        w.manifest(grasp={"capture": '"../c.json"'}))[1]),
    "capture_dotdot_back_in": (DATA, ["outside the manifest"], lambda w: w.manifest(
        grasp={"capture": '"../../../../../../../etc/hostname.json"'})),
    "mapping_outside_folder": (DATA, ["outside the manifest"], lambda w: w.manifest(
        obj={"name": '"box"', "file": '"box.obj"'},
        grasp={"object": '"box"', "capture": '"good_small.bvh"', "mapping": '"../map.toml"'})),
    "hand_outside_folder": (DATA, ["outside the manifest"], lambda w: w.manifest(top='[dataset]\nhand = "../h.json"\n')),
    "hand_missing": (DATA, ["not found|hand"], lambda w: w.manifest(top='[dataset]\nhand = "h.json"\n')),
    "hand_not_json": (DATA, ["JSON|hand"], lambda w: ((w.d / "h.json").write_text("{"),
                                                      w.manifest(top='[dataset]\nhand = "h.json"\n'))[1]),
    "hand_deep_json": (DATA, ["nested"], lambda w: ((w.d / "h.json").write_text(_deep_json(100000)),
                                                    w.manifest(top='[dataset]\nhand = "h.json"\n'))[1]),
    "two_names_one_mesh_file": (DATA, ["same mesh"], lambda w: w.manifest(
        extra='\n[[objects]]\nname = "twin"\nfile = "gen/scene.obj"\nunits = "m"\n')),
    "two_names_one_geometry": (DATA, ["same mesh geometry"], lambda w: (
        shutil.copy(w.d / "gen" / "scene.obj", w.d / "gen" / "copy.obj"),
        w.manifest(extra='\n[[objects]]\nname = "twin"\nfile = "gen/copy.obj"\nunits = "m"\n'))[1]),
    "object_defined_twice": (DATA, ["defined twice"], lambda w: w.manifest(
        extra='\n[[objects]]\nname = "scene"\nfile = "box.obj"\nunits = "m"\n')),
    # --- special files ----------------------------------------------------------------------------------
    "manifest_fifo": (DATA, ["FIFO"], lambda w: w.ingest(w.fifo("m.toml"))),
    "manifest_dev_zero": (DATA, ["device|outside"], lambda w: w.ingest(w.link("m.toml", "/dev/zero"))),
    "manifest_directory": (DATA, ["directory"], lambda w: w.ingest((w.d / "dir.toml", (w.d / "dir.toml").mkdir())[0])),
    "manifest_missing": (DATA, ["not found"], lambda w: w.ingest(w.d / "nope.toml")),
    "manifest_dangling_link": (DATA, ["not found"], lambda w: w.ingest(w.link("m.toml", str(w.d / "gone")))),
    "manifest_nul_byte": (DATA, ["NUL"], lambda w: ((w.d / "m.toml").write_bytes(b'[dataset]\nname = "a\0"\n'),
                                                    w.ingest(w.d / "m.toml"))[1]),
    "manifest_bad_utf8": (DATA, ["UTF-8"], lambda w: ((w.d / "m.toml").write_bytes(b'# \xff\xfe\n'),
                                                      w.ingest(w.d / "m.toml"))[1]),
    "manifest_binary": (DATA, ["UTF-8|NUL|TOML"], lambda w: ((w.d / "m.toml").write_bytes(bytes(range(256)) * 4),
                                                             w.ingest(w.d / "m.toml"))[1]),
    "manifest_empty": (DATA, ["grasps|objects|empty|nothing"], lambda w: ((w.d / "m.toml").write_text(""),
                                                                         w.ingest(w.d / "m.toml"))[1]),
    "mesh_fifo": (DATA, ["FIFO"], lambda w: (w.fifo("p.obj"), w.manifest(obj={"file": '"p.obj"'}))[1]),
    "mesh_dev_zero": (DATA, ["device|outside"], lambda w: (w.link("z.obj", "/dev/zero"), w.manifest(obj={"file": '"z.obj"'}))[1]),
    "mesh_directory": (DATA, ["directory"], lambda w: ((w.d / "d.obj").mkdir(), w.manifest(obj={"file": '"d.obj"'}))[1]),
    "mesh_dangling_link": (DATA, ["not found"], lambda w: (w.link("l.obj", str(w.d / "gone.obj")),
                                                           w.manifest(obj={"file": '"l.obj"'}))[1]),
    "capture_fifo": (DATA, ["FIFO"], lambda w: (w.fifo("p.json"), w.manifest(grasp={"capture": '"p.json"'}))[1]),
    "capture_dev_zero": (DATA, ["device|outside"], lambda w: (w.link("z.json", "/dev/zero"),
                                                      w.manifest(grasp={"capture": '"z.json"'}))[1]),
    "capture_dev_null": (DATA, ["device|outside"], lambda w: (w.link("n.json", "/dev/null"),
                                                      w.manifest(grasp={"capture": '"n.json"'}))[1]),
    "capture_directory": (DATA, ["directory"], lambda w: ((w.d / "d.json").mkdir(),
                                                          w.manifest(grasp={"capture": '"d.json"'}))[1]),
    "capture_dangling_link": (DATA, ["not found"], lambda w: (w.link("l.json", str(w.d / "gone.json")),
                                                              w.manifest(grasp={"capture": '"l.json"'}))[1]),
    "bvh_fifo": (DATA, ["FIFO"], lambda w: (w.fifo("p.bvh"), w.manifest(
        obj={"name": '"box"', "file": '"box.obj"'},
        grasp={"object": '"box"', "capture": '"p.bvh"', "mapping": '"simple_map.toml"'}))[1]),
    "mapping_fifo": (DATA, ["FIFO"], lambda w: (w.fifo("p.toml"), w.manifest(
        obj={"name": '"box"', "file": '"box.obj"'},
        grasp={"object": '"box"', "capture": '"good_small.bvh"', "mapping": '"p.toml"'}))[1]),
    # --- meshes: units sanity and damaged files ---------------------------------------------------------
    "mesh_mm_declared_m": (DATA, ["implausible", "millimetres"], lambda w: w.mesh(_box_obj(97.0), "ball.obj")),
    "mesh_m_declared_mm": (DATA, ["implausible", "metres"], lambda w: w.mesh(_box_obj(0.08), "b.obj", '"mm"')),
    "mesh_tiny_in_m": (DATA, ["implausible"], lambda w: w.mesh(_box_obj(0.002), "t.obj")),
    "mesh_huge_in_m": (DATA, ["implausible"], lambda w: w.mesh(_box_obj(5.0), "h.obj")),
    "mesh_cm_declared_mm": (DATA, ["implausible"], lambda w: w.mesh(_box_obj(3.0), "c.obj", '"mm"')),
    "mesh_1p9_no_units": (DATA, ["ambiguous"], lambda w: w.mesh(_box_obj(1.9), "u.obj", None)),
    "mesh_50_no_units": (DATA, ["millimetres|centimetres"], lambda w: w.mesh(_box_obj(50.0), "u.obj", None)),
    "mesh_1e300": (DATA, ["implausible|infinite|NaN"], lambda w: w.mesh(_box_obj(1e300), "x.obj")),
    "stl_wrong_count": (DATA, ["binary STL", "triangles"], lambda w: w.mesh(_stl(10, 3), "w.stl")),
    "stl_count_overflow": (DATA, ["binary STL"], lambda w: w.mesh(_stl(2**32 - 1, 1), "o.stl")),
    "stl_short": (DATA, ["too short"], lambda w: w.mesh(b"\0" * 40, "s.stl")),
    "stl_solid_binary": (DATA, ["STL"], lambda w: w.mesh(b"solid " + bytes(range(128, 256)) * 3, "sb.stl")),
    "obj_garbage": (DATA, ["mesh|empty|triangle"], lambda w: w.mesh("this is not a mesh\n" * 5, "g.obj")),
    "obj_empty": (DATA, ["empty|triangle"], lambda w: w.mesh("", "e.obj")),
    "obj_nan_vertex": (DATA, ["NaN"], lambda w: w.mesh(_box_obj(0.08).replace("v 0 0 0", "v nan 0 0"), "n.obj")),
    "obj_face_index_out_of_range": (DATA, ["mesh|index|face"], lambda w: w.mesh(_box_obj(0.08) + "f 1 2 99\n", "f.obj")),
    "ply_bad_header": (DATA, ["mesh|PLY|read"], lambda w: w.mesh("ply\nformat ascii 1.0\nelement vertex -5\n", "b.ply")),
    "mesh_unknown_extension": (DATA, ["unsupported"], lambda w: w.mesh(_box_obj(0.08), "m.xyz")),
    # --- JSON captures ----------------------------------------------------------------------------------
    "json_duplicate_joint": (DATA, ["twice"], lambda w: w.capture_edit(lambda d: json.dumps(d).replace(
        '"joints": {', '"joints": {"thumb_cmc_flex": 1.0, ', 1))),
    "json_duplicate_top_key": (DATA, ["twice"], lambda w: w.capture_edit(lambda d: json.dumps(d).replace(
        '{"format"', '{"subject": "a", "format"', 1).replace('"subject": ""', '"subject": "b"'))),
    "json_deep_nesting": (DATA, ["nested"], lambda w: w.capture(_deep_json(100000))),
    "json_deep_in_field": (DATA, ["nested"], lambda w: w.capture_edit(lambda d: json.dumps(d).replace(
        '"subject": ""', '"subject": ' + _deep_json(500)))),
    "json_5000_digit_angle": (DATA, ["absurd|digits"], lambda w: w.capture_edit(_set_angle("1" * 5000))),
    "json_401_digit_angle": (DATA, ["absurd|digits"], lambda w: w.capture_edit(_set_angle("9" * 401))),
    "json_overflow_float_angle": (DATA, ["NaN or infinite"], lambda w: w.capture_edit(_set_angle("1e999"))),
    "json_nan_angle": (DATA, ["NaN or infinite"], lambda w: w.capture_edit(_set_angle("NaN"))),
    "json_infinity_angle": (DATA, ["NaN or infinite"], lambda w: w.capture_edit(_set_angle("-Infinity"))),
    "json_bool_angle": (DATA, ["must be a number"], lambda w: w.capture_edit(_set_angle("true"))),
    "json_string_angle": (DATA, ["must be a number"], lambda w: w.capture_edit(_set_angle('"10"'))),
    "json_huge_float_angle": (DATA, ["limit|beyond|deg"], lambda w: w.capture_edit(_set_angle("1e300"))),
    "json_long_number_literal": (DATA, ["number literal"], lambda w: w.capture_edit(_set_angle("1." + "0" * 100))),
    "json_nul_in_key": (DATA, ["NUL"], lambda w: w.capture_edit(lambda d: json.dumps(d).replace(
        '"thumb_cmc_flex"', '"thumb\\u0000cmc_flex"', 1))),
    "json_lone_surrogate_key": (DATA, ["surrogate"], lambda w: w.capture_edit(lambda d: json.dumps(d).replace(
        '"thumb_cmc_flex"', '"thumb\\ud800"', 1))),
    "json_lone_surrogate_subject": (DATA, ["surrogate"], lambda w: w.capture_edit(
        lambda d: json.dumps(d).replace('"subject": ""', '"subject": "\\udfff"'))),
    "json_invalid_utf8": (DATA, ["UTF-8"], lambda w: w.capture(b'{"format": "\xff"}')),
    "json_raw_nul": (DATA, ["NUL"], lambda w: w.capture(b'{"format": "a\x00"}')),
    "json_not_json": (DATA, ["not valid JSON"], lambda w: w.capture("{format: capture}")),
    "json_empty_file": (DATA, ["not valid JSON"], lambda w: w.capture("")),
    "json_top_level_list": (DATA, ["object|table|must"], lambda w: w.capture("[1, 2]")),
    "json_frames_empty": (DATA, ["frames"], lambda w: w.capture_edit(lambda d: d.update(frames=[]))),
    "json_frames_dict": (DATA, ["frames"], lambda w: w.capture_edit(lambda d: d.update(frames={}))),
    "json_wrist_missing": (DATA, ["wrist"], lambda w: w.capture_edit(lambda d: d["frames"][0].pop("wrist") and None)),
    "json_quaternion_zero": (DATA, ["quaternion"], lambda w: w.capture_edit(
        lambda d: d["frames"][0]["wrist"].update(quaternion=[0, 0, 0, 0]))),
    "json_position_far": (DATA, ["contact|far|reach"], lambda w: w.capture_edit(
        lambda d: d["frames"][0]["wrist"].update(position=[1000.0, 0, 0]))),
    "json_length_units_mm": (DATA, ["contact|far|reach"], lambda w: w.capture_edit(lambda d: d.update(length_units="mm"))),
    "json_length_units_bad": (DATA, ["length_units"], lambda w: w.capture_edit(lambda d: d.update(length_units="furlong"))),
    "json_angle_units_bad": (DATA, ["angle_units"], lambda w: w.capture_edit(lambda d: d.update(angle_units="grad"))),
    "json_version_bad": (DATA, ["version"], lambda w: w.capture_edit(lambda d: d.update(version=99))),
    "json_times_decrease": (DATA, ["increase"], lambda w: w.capture_edit(
        lambda d: d.update(frames=[dict(d["frames"][0], time=1.0), dict(d["frames"][0], time=0.5)]))),
    # --- CSV captures -----------------------------------------------------------------------------------
    "csv_5000_digits": (DATA, ["NaN or infinite|absurd|digits"], lambda w: _csv(w, "1" * 5000)),
    "csv_inf": (DATA, ["NaN or infinite"], lambda w: _csv(w, "inf")),
    "csv_nul": (DATA, ["NUL"], lambda w: _csv(w, "0\x00")),
    "csv_word": (DATA, ["non-numeric"], lambda w: _csv(w, "ten")),
    "csv_ragged": (DATA, ["values for"], lambda w: _csv(w, "0,0")),
    # --- BVH and mappings -------------------------------------------------------------------------------
    "bvh_deep_hierarchy": (DATA, ["nested"], lambda w: _bvh(w, _deep_bvh(3000))),
    "bvh_401_digit_value": (DATA, ["non-finite|NaN or infinite"], lambda w: _bvh(
        w, GOOD_BVH.replace("OFFSET 0 0 0", "OFFSET " + "9" * 401 + " 0 0", 1))),
    "bvh_5000_digit_channels": (DATA, ["non-numeric"], lambda w: _bvh(w, GOOD_BVH.replace("CHANNELS 6", "CHANNELS " + "6" * 5000, 1))),
    "bvh_nul": (DATA, ["NUL"], lambda w: _bvh(w, GOOD_BVH.replace("ROOT", "RO\x00OT", 1))),
    "bvh_binary": (DATA, ["UTF-8|NUL"], lambda w: ((w.d / "x.bvh").write_bytes(bytes(range(256))), _bvh_ref(w))[1]),
    "mapping_deep": (DATA, ["nested|TOML"], lambda w: _mapping(w, "x = " + _deep_json(3000) + "\n")),
    "mapping_inf": (DATA, ["finite"], lambda w: _mapping(w, "[capture]\nlength_units = \"cm\"\nwrist = \"RightHand\"\n"
                                                           "scale = inf\n")),
    "mapping_5000_digits": (DATA, ["absurd"], lambda w: _mapping(w, "x = " + "7" * 5000 + "\n")),
    # --- command-line arguments -------------------------------------------------------------------------
    "query_top_zero": (USAGE, ["--top", "positive"], lambda w: w.query("--top", "0")),
    "query_top_negative": (USAGE, ["--top"], lambda w: w.query("--top", "-1")),
    "query_top_word": (USAGE, ["--top", "integer"], lambda w: w.query("--top", "ten")),
    "query_top_huge": (USAGE, ["--top", "plausible"], lambda w: w.query("--top", "9" * 5000)),
    "query_mass_inf": (USAGE, ["--mass", "finite"], lambda w: w.query("--mass", "inf")),
    "query_mass_nan": (USAGE, ["--mass", "finite"], lambda w: w.query("--mass", "nan")),
    "query_mass_negative": (USAGE, ["--mass"], lambda w: w.query("--mass", "-2")),
    "query_mass_zero": (USAGE, ["--mass"], lambda w: w.query("--mass", "0")),
    "query_seed_negative": (USAGE, ["--seed"], lambda w: w.query("--seed", "-1")),
    "query_seed_float": (USAGE, ["--seed"], lambda w: w.query("--seed", "1e3")),
    "query_seed_huge": (USAGE, ["--seed"], lambda w: w.query("--seed", "9" * 30)),
    "query_units_km": (USAGE, ["--units"], lambda w: w.query("--units", "km")),
    "query_region_deep_json": (DATA, ["nested"], lambda w: w.query("--region", '{"a":' * 5000 + "1" + "}" * 5000)),
    "query_region_duplicate_key": (DATA, ["twice"], lambda w: w.query(
        "--region", '{"sphere": {"center": [0,0,0], "radius": 0.1, "radius": 0.2}}')),
    "query_region_radius_bool": (DATA, ["radius"], lambda w: w.query(
        "--region", '{"sphere": {"center": [0,0,0], "radius": true}}')),
    "query_region_short_box": (DATA, ["box needs 6"], lambda w: w.query("--region", "box:1,2")),
    "query_region_inf": (DATA, ["finite"], lambda w: w.query("--region", "sphere:0,0,0,inf")),
    "query_mesh_fifo": (DATA, ["FIFO"], lambda w: w.query(mesh=w.fifo("q.obj"))),
    "query_mesh_directory": (DATA, ["directory"], lambda w: w.query(mesh=((w.d / "q.obj").mkdir(), w.d / "q.obj")[1])),
    "query_mesh_dev_zero": (DATA, ["device|outside"], lambda w: w.query(mesh=w.link("q.obj", "/dev/zero"))),
    "query_mesh_mm_as_m": (DATA, ["implausible"], lambda w: w.query(mesh=(
        (w.d / "big.obj").write_text(_box_obj(80.0)), w.d / "big.obj")[1])),
    "query_task_fifo": (DATA, ["FIFO"], lambda w: w.query("--task", str(w.fifo("t.json")))),
    "query_task_deep": (DATA, ["nested"], lambda w: w.query("--task", str(((w.d / "t.json").write_text(
        _deep_json(100000)), w.d / "t.json")[1]))),
    "query_task_duplicate": (DATA, ["twice"], lambda w: w.query("--task", str(((w.d / "t.json").write_text(
        '{"name": "a", "name": "b"}'), w.d / "t.json")[1]))),
    "ingest_mass_inf": (USAGE, ["--mass"], lambda w: ["ingest", "--capture", str(w.d / "gen" / "scene.json"), "--mesh",
                                                     str(w.d / "gen" / "scene.obj"), "--units", "m", "--mass", "inf",
                                                     "--library", str(w.lib)]),
    "ingest_time_nan": (USAGE, ["--time"], lambda w: ["ingest", "--capture", str(w.d / "gen" / "scene.json"), "--mesh",
                                                     str(w.d / "gen" / "scene.obj"), "--time", "nan",
                                                     "--library", str(w.lib)]),
    "ingest_quick_capture_fifo": (DATA, ["FIFO"], lambda w: ["ingest", "--capture", str(w.fifo("f.json")), "--mesh",
                                                             str(w.d / "gen" / "scene.obj"), "--units", "m",
                                                             "--library", str(w.lib), "--no-progress"]),
    "ingest_quick_mesh_mm_as_m": (DATA, ["implausible"], lambda w: [
        "ingest", "--capture", str(w.d / "gen" / "scene.json"), "--mesh",
        str(((w.d / "big.obj").write_text(_box_obj(80.0)), w.d / "big.obj")[1]), "--units", "m",
        "--library", str(w.lib), "--no-progress"]),
    "ingest_manifest_and_capture": (USAGE, ["not both"], lambda w: w.ingest(w.d / "m_good.toml", "--capture", "x.json")),
    "compact_timeout_negative": (USAGE, ["--timeout"], lambda w: ["compact", "--library", str(w.lib), "--timeout", "-1"]),
    "migrate_timeout_inf": (USAGE, ["--timeout"], lambda w: ["migrate", "--library", str(w.lib), "--timeout", "inf"]),
    "validate_not_a_library": (DATA, ["not a grasplib library"], lambda w: ["validate", "--library", str(w.d / "none")]),
    "info_library_is_a_file": (DATA, ["not a library directory"], lambda w: ["info", "--library", str(w.d / "box.obj")]),
    "init_on_a_file": (DATA, ["not a directory"], lambda w: ["init", "--library", str(w.d / "box.obj")]),
    "init_on_existing_library": (DATA, ["already exists"], lambda w: ["init", "--library", str(w.lib)]),
    "index_status_nowhere": (DATA, ["not a grasplib library"], lambda w: ["index", "status", "--library", str(w.d / "no")]),
    "hand_pose_deep": (DATA, ["nested"], lambda w: ["hand", "render", "--pose", _deep_json(100000), "--out",
                                                    str(w.d / "h.png")]),
    "hand_pose_duplicate": (DATA, ["twice"], lambda w: ["hand", "render", "--pose", '{"index_mcp_flex": 1, '
                                                        '"index_mcp_flex": 2}', "--out", str(w.d / "h.png")]),
    "unknown_command": (USAGE, ["invalid choice"], lambda w: ["frobnicate"]),
    "missing_library_option": (USAGE, ["--library"], lambda w: ["info"]),
    "unknown_option": (USAGE, ["unrecognized"], lambda w: ["info", "--library", str(w.lib), "--colour"]),
}


def _csv(w: Work, value: str) -> list:
    from grasplib.hand import load_hand
    from ingest import write_capture_csv

    h = load_hand()
    p = w.d / "c.csv"
    write_capture_csv(p, np.zeros(len(h.dof_names)), h.dof_names, np.eye(4))
    lines = p.read_text().splitlines()
    cells = lines[-1].split(",")
    cells[-1] = value
    lines[-1] = ",".join(cells)
    p.write_text("\n".join(lines) + "\n")
    return w.manifest(grasp={"capture": '"c.csv"'})


def _bvh_ref(w: Work) -> list:
    return w.manifest(obj={"name": '"box"', "file": '"box.obj"'},
                      grasp={"object": '"box"', "capture": '"x.bvh"', "mapping": '"simple_map.toml"'})


def _mapping(w: Work, text: str) -> list:
    (w.d / "map.toml").write_text(text)
    return w.manifest(obj={"name": '"box"', "file": '"box.obj"'},
                      grasp={"object": '"box"', "capture": '"good_small.bvh"', "mapping": '"map.toml"'})


@pytest.fixture(scope="module")
def corpus(tmp_path_factory):
    """The corpus data (with its generated scene) and a small indexed library holding the good grasp."""
    import index
    from grasplib.library import Library

    root = tmp_path_factory.mktemp("corpus")
    shutil.copytree(BAD, root / "data")
    _generate(root / "data")
    lib = root / "lib"
    assert main(["ingest", str(root / "data" / "m_good.toml"), "--library", str(lib), "--no-progress"]) == 0
    index.build(Library.open(lib), progress=False)
    return root


def test_corpus_is_large_enough():
    assert len(CASES) >= 120


@pytest.mark.parametrize("case", sorted(CASES))
def test_bad_input_refused_cleanly(case, corpus, tmp_path, capsys):
    code, words, setup = CASES[case]
    d = tmp_path / "data"
    shutil.copytree(corpus / "data", d, symlinks=True)
    lib = tmp_path / "lib"
    shutil.copytree(corpus / "lib", lib)
    w = Work(d, lib)
    argv = [str(a) for a in setup(w)]
    before = _digest(lib)
    capsys.readouterr()
    rc = main(argv)
    out, err = capsys.readouterr()
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert rc == code, (rc, err)
    assert len(lines) == 1, err
    assert "Traceback" not in err and "internal error" not in err, err
    for word in words:
        assert any(x in lines[0] for x in word.split("|")), f"{word!r} not in: {lines[0]}"
    assert _digest(lib) == before


# --- inputs that must be accepted ---------------------------------------------------------------------

def test_bom_is_accepted_in_json_csv_and_toml(corpus, tmp_path):
    d = tmp_path / "data"
    shutil.copytree(corpus / "data", d)
    w = Work(d, tmp_path / "lib")
    (d / "c.json").write_bytes(b"\xef\xbb\xbf" + (d / "gen" / "scene.json").read_bytes())
    argv = w.manifest(grasp={"capture": '"c.json"'})
    m = Path(argv[1])
    m.write_bytes(b"\xef\xbb\xbf" + m.read_bytes())
    assert main(argv) == 0
    from grasplib.hand import load_hand
    from ingest import read_capture_json, write_capture_csv

    dofs = load_hand().dof_names
    cap = read_capture_json(d / "gen" / "scene.json")  # the same grasp as a CSV capture saved with a BOM
    write_capture_csv(d / "c.csv", cap.joint_vector(dofs, 0), dofs, cap.wrist[0])
    (d / "c.csv").write_bytes(b"\xef\xbb\xbf" + (d / "c.csv").read_bytes())
    assert main(w.manifest(grasp={"capture": '"c.csv"'})) == 0


def test_relative_hand_path_resolves_from_the_manifest_folder(corpus, tmp_path, monkeypatch):
    from importlib import resources

    from grasplib.hand import load_hand  # noqa: F401 - the packaged hand file is copied next to the manifest

    d = tmp_path / "data"
    shutil.copytree(corpus / "data", d)
    shutil.copy(resources.files("grasplib") / "data" / "hand_default.json", d / "myhand.json")
    w = Work(d, tmp_path / "lib")
    argv = w.manifest(top='[dataset]\nhand = "myhand.json"\n')
    monkeypatch.chdir(tmp_path)  # not the manifest's folder
    assert main(argv) == 0


def test_any_size_and_outside_paths_flags(corpus, tmp_path):
    d = tmp_path / "data"
    shutil.copytree(corpus / "data", d)
    w = Work(d, tmp_path / "lib")
    (tmp_path / "c.json").write_bytes((d / "gen" / "scene.json").read_bytes())
    argv = w.manifest(grasp={"capture": '"../c.json"'})
    assert main(argv) == DATA
    assert main(argv + ["--allow-outside-paths"]) == 0


def test_input_limits_are_settable(tmp_path):
    from grasplib.errors import InputError
    from grasplib.inputs import load_json, use_limits
    from grasplib.params import DEFAULT

    p = tmp_path / "a.json"
    p.write_text(json.dumps({"a": [[[1]]], "b": "x" * 100}))
    assert load_json(p)["a"] == [[[1]]]
    with use_limits(DEFAULT.replace(input_max_depth=2)):
        with pytest.raises(InputError, match="nested"):
            load_json(p)
    with use_limits(DEFAULT.replace(input_max_text_bytes=50)):
        with pytest.raises(InputError, match="limit"):
            load_json(p)
    with use_limits(DEFAULT.replace(input_max_text=10)):
        with pytest.raises(InputError, match="characters"):
            load_json(p)


@pytest.mark.parametrize("which", ["segments", "index"])
def test_query_refuses_a_damaged_library(corpus, tmp_path, capsys, which):
    """A flipped bit in a segment or the index: `query` and `info` refuse in one line naming the file."""
    from grasplib.library.manifest import read_manifest

    lib = tmp_path / "lib"
    shutil.copytree(corpus / "lib", lib)
    m = read_manifest(lib)
    rel = next(f for f in m.files() if f.startswith(which))
    p = lib / rel
    data = bytearray(p.read_bytes())
    data[len(data) // 3] ^= 0x04
    p.write_bytes(bytes(data))
    w = Work(corpus / "data", lib)
    for argv in (w.query(), ["info", "--library", str(lib)]):
        capsys.readouterr()
        assert main([str(a) for a in argv]) == DATA
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and "checksum mismatch" in err[0] and p.name in err[0], err
    assert not (corpus / "data" / "out").exists()
