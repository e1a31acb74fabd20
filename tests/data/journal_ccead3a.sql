BEGIN TRANSACTION;
CREATE TABLE intents (
    id INTEGER PRIMARY KEY AUTOINCREMENT,
    job_id INTEGER NOT NULL,
    from_state TEXT,
    to_state TEXT NOT NULL,
    reason TEXT NOT NULL,
    actor TEXT NOT NULL,
    moves TEXT NOT NULL,            -- JSON [[src, dst], ...] relative to the root
    fields TEXT NOT NULL,           -- JSON of the JobRecord fields to set
    at REAL NOT NULL
);
CREATE TABLE jobs (
    id INTEGER PRIMARY KEY AUTOINCREMENT,
    name TEXT NOT NULL,
    state TEXT NOT NULL,
    created_at REAL NOT NULL,
    updated_at REAL NOT NULL,
    folder TEXT,
    data TEXT NOT NULL              -- the rest of JobRecord, as JSON
);
INSERT INTO "jobs" VALUES(1,'good','awaiting_clear',1.79771268019480705258e+09,1.79771268495510768889e+09,'released/00001-good','{"files": [{"role": "model", "name": "good.stl", "path": "good.stl", "sha256": "bde91ad2ecdf9b330c805b94f577d0279d1ea1f1dffa07de6b9c0775d75cc1e4", "size": 10484, "symlink": false}, {"role": "gcode", "name": "good.gcode", "path": "good.gcode", "sha256": "f4991a526a3a5ff22e56a9dbff815e19c4c52fe1984eb3f35d36624171dadd18", "size": 48491, "symlink": false}], "decision": "release", "reasons": [], "warnings": [], "report": "reports/00001-good.html", "reports": {"json": "reports/00001-good.json", "html": "reports/00001-good.html", "png": "reports/00001-good.png"}, "release_mode": "stream", "last_acked": 1449, "lines_total": 1449, "override": null, "cancel_requested": null, "resolution": {"layer_height_mm": 0.5, "xy_mm": 0.4, "overlap_mm": 0.25, "build_volume_mm": [200.0, 200.0, 200.0], "nozzle_diameter_mm": 0.4, "profile": "generic", "source": "layer_height gcode (; layer_height = 0.5), xy gcode (; nozzle_diameter = 0.4) nozzle diameter, overlap default, build_volume profile generic (smaller than printer)", "sources": {"layer_height_mm": "gcode (; layer_height = 0.5)", "nozzle_diameter_mm": "gcode (; nozzle_diameter = 0.4)", "xy_mm": "gcode (; nozzle_diameter = 0.4) nozzle diameter", "build_volume_mm": "profile generic (smaller than printer)", "overlap_mm": "default"}}}');
INSERT INTO "jobs" VALUES(2,'leaky','held',1.79771268029341101642e+09,1.79771268388015651698e+09,'held/00002-leaky','{"files": [{"role": "model", "name": "leaky.stl", "path": "leaky.stl", "sha256": "e710b07ab0fb0bb6e7c3d5abff010514e7591bf8cd6e1a1b3261678aa7e2f1d1", "size": 584, "symlink": false}], "decision": "hold", "reasons": ["watertight: The print leaks: inside air reaches the outside at layer 19 (z 9.50 mm) at x 10.2, y 10.2 mm."], "warnings": [], "report": "reports/00002-leaky.html", "reports": {"json": "reports/00002-leaky.json", "html": "reports/00002-leaky.html", "png": "reports/00002-leaky.png"}, "release_mode": null, "last_acked": null, "lines_total": null, "override": null, "cancel_requested": null, "resolution": {"layer_height_mm": 0.5, "xy_mm": 0.5, "overlap_mm": 0.25, "build_volume_mm": [200.0, 200.0, 200.0], "nozzle_diameter_mm": 0.4, "profile": "generic", "source": "layer_height cli, xy cli, overlap default, build_volume profile generic (smaller than printer)", "sources": {"layer_height_mm": "cli", "nozzle_diameter_mm": "profile generic", "xy_mm": "cli", "build_volume_mm": "profile generic (smaller than printer)", "overlap_mm": "default"}}}');
INSERT INTO "jobs" VALUES(3,'island','held',1.79771268031361031525e+09,1.79771268424470257764e+09,'held/00003-island','{"files": [{"role": "model", "name": "island.stl", "path": "island.stl", "sha256": "f2b2c4e03ef815d727c19828c300f2473d3e82e61bf073a1e0c8a61228e466d6", "size": 1284, "symlink": false}], "decision": "hold", "reasons": ["no islands: The printed solid has 1 island(s) starting in mid-air (expected at most 0): layer 15 (z 7.50 mm) at x 10.2, y 10.2 mm."], "warnings": [], "report": "reports/00003-island.html", "reports": {"json": "reports/00003-island.json", "html": "reports/00003-island.html", "png": "reports/00003-island.png"}, "release_mode": null, "last_acked": null, "lines_total": null, "override": null, "cancel_requested": null, "resolution": {"layer_height_mm": 0.5, "xy_mm": 0.5, "overlap_mm": 0.25, "build_volume_mm": [200.0, 200.0, 200.0], "nozzle_diameter_mm": 0.4, "profile": "generic", "source": "layer_height cli, xy cli, overlap default, build_volume profile generic (smaller than printer)", "sources": {"layer_height_mm": "cli", "nozzle_diameter_mm": "profile generic", "xy_mm": "cli", "build_volume_mm": "profile generic (smaller than printer)", "overlap_mm": "default"}}}');
CREATE TABLE meta (key TEXT PRIMARY KEY, value TEXT NOT NULL);
CREATE TABLE transitions (
    id INTEGER PRIMARY KEY AUTOINCREMENT,
    job_id INTEGER NOT NULL,
    at REAL NOT NULL,
    from_state TEXT,
    to_state TEXT NOT NULL,
    reason TEXT NOT NULL,
    actor TEXT NOT NULL
);
INSERT INTO "transitions" VALUES(1,1,1.79771268019480705258e+09,NULL,'queued','submitted','daemon');
INSERT INTO "transitions" VALUES(2,2,1.79771268029341101642e+09,NULL,'queued','submitted','daemon');
INSERT INTO "transitions" VALUES(3,3,1.79771268031361031525e+09,NULL,'queued','submitted','daemon');
INSERT INTO "transitions" VALUES(4,1,1.79771268071591210362e+09,'queued','analysing','analysis started','daemon');
INSERT INTO "transitions" VALUES(5,1,1.79771268352103066445e+09,'analysing','ready','judged release; waiting for the printer (stream)','daemon');
INSERT INTO "transitions" VALUES(6,2,1.79771268352942800521e+09,'queued','analysing','analysis started','daemon');
INSERT INTO "transitions" VALUES(7,1,1.79771268353729248047e+09,'ready','releasing','releasing to sim://demo (stream)','daemon');
INSERT INTO "transitions" VALUES(8,1,1.7977126835901930332e+09,'releasing','printing','streaming 1449 lines','daemon');
INSERT INTO "transitions" VALUES(9,2,1.79771268388015651698e+09,'analysing','held','watertight: The print leaks: inside air reaches the outside at layer 19 (z 9.50 mm) at x 10.2, y 10.2 mm.','daemon');
INSERT INTO "transitions" VALUES(10,3,1.7977126838822443485e+09,'queued','analysing','analysis started','daemon');
INSERT INTO "transitions" VALUES(11,3,1.79771268424470257764e+09,'analysing','held','no islands: The printed solid has 1 island(s) starting in mid-air (expected at most 0): layer 15 (z 7.50 mm) at x 10.2, y 10.2 mm.','daemon');
INSERT INTO "transitions" VALUES(12,1,1.79771268495510768889e+09,'printing','awaiting_clear','printed: the final M400 was acknowledged (1449 lines, 0 resends)','daemon');
INSERT INTO "transitions" VALUES(13,2,1.7977126849569885731e+09,'held','held','printer shows: M117 Held: leaky','daemon');
INSERT INTO "transitions" VALUES(14,3,1.79771268495742607114e+09,'held','held','printer shows: M117 Held: island','daemon');
CREATE INDEX jobs_state ON jobs(state);
CREATE INDEX transitions_job ON transitions(job_id);
DELETE FROM "sqlite_sequence";
INSERT INTO "sqlite_sequence" VALUES('jobs',3);
INSERT INTO "sqlite_sequence" VALUES('intents',12);
INSERT INTO "sqlite_sequence" VALUES('transitions',14);
COMMIT;
