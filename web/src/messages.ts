// The ILP messages the page reads, as the server sends them (JSON, docs/messages.md). Written
// by hand from ilp.messages.telemetry: each interface holds the fields the page uses or may
// use, with the models' names and units (positions in the flight plane: x east, y north,
// z up, metres; times t_s in seconds of flight time since the flight's epoch).

/** The envelope every message starts with. */
export interface Envelope {
  kind: string;
  version: number;
  seq: number;
  t_s: number;
}

export type Vec2 = [number, number];
export type Vec3 = [number, number, number];
/** x_min, y_min, x_max, y_max, metres. */
export type Bounds = [number, number, number, number];

export interface CameraPose {
  p_cam_in_world_m: Vec3;
  /** Scalar-first unit quaternion of R_world_from_cam. */
  q_world_from_cam_wxyz: [number, number, number, number];
}

export interface Thumbnail {
  format: "jpeg" | "png";
  /** The compressed image, standard padded base64. */
  data: string;
  rows: number;
  cols: number;
  /** The pyramid level (the frame reduced 2**level times). */
  level: number;
  dn_low: number;
  dn_high: number;
}

export interface FrameAcquired extends Envelope {
  kind: "frame_acquired";
  frame: number;
  /** null: an altimeter drop-out. */
  altimeter_range_m: number | null;
  height_m: number;
  cycle_s: number;
  next_trigger_s: number;
  image_rows: number;
  image_cols: number;
  thumbnail: Thumbnail;
}

export type NavMethod = "start" | "resection" | "relative" | "predicted" | "lost";

export interface PoseRelative extends Envelope {
  kind: "pose_relative";
  frame: number;
  method: NavMethod;
  /** null exactly when the frame is lost. */
  pose: CameraPose | null;
  tracks: number;
  inliers: number;
  height_agl_m: number | null;
  /** Where the tracked points are in this frame: (column, row), full-resolution pixels
   * (at most 400 of them, evenly picked; empty when the frame was not tracked). */
  tracked_px?: [number, number][];
}

export interface PoseFused extends Envelope {
  kind: "pose_fused";
  frame: number;
  pose: CameraPose;
  /** 6×6 over (dp_x, dp_y, dp_z, dtheta_x, dtheta_y, dtheta_z), metres and radians. */
  covariance: number[][];
  fixes: number;
}

export interface AbsoluteFixAttempt extends Envelope {
  kind: "absolute_fix";
  frame: number;
  accepted: boolean;
  /** A refusal's reason (null when accepted). */
  reason: string | null;
  window_frames: [number, number];
  window_m: number;
  bounds_m: Bounds;
  confidence: number | null;
  /** The fixed position of `frame` (accepted only). */
  xy_m: Vec2 | null;
  /** Its 2×2 covariance given to the fusion, m² (accepted only). */
  covariance_xy_m2: [Vec2, Vec2] | null;
}

export interface RichnessAssessed extends Envelope {
  kind: "richness";
  /** The frame assessed (t_s is when the assessment was made). */
  frame: number;
  /** In [0, 1]; null: not rated. */
  richness: number | null;
  system: string | null;
  reason: string | null;
}

export interface TimeBudget extends Envelope {
  kind: "time_budget";
  frame: number;
  cycle_s: number;
  /** The step's time on the flight computer. */
  onboard_s: number;
  overran: boolean;
}

export interface StoreOccupancy extends Envelope {
  kind: "store_occupancy";
  stored_bytes: number;
  capacity_bytes: number;
  products: number;
  raw_products: number;
  pending_products: number;
}

export interface PassStarted extends Envelope {
  kind: "pass_start";
  pass_key: string;
  orbiter: string;
  aos_utc: string;
  los_utc: string;
  predicted_bytes: number;
  planned_bytes: number;
  planned_products: number;
}

export interface PassEnded extends Envelope {
  kind: "pass_end";
  pass_key: string;
  orbiter: string;
  aos_utc: string;
  /** When the pass ended. */
  los_utc: string;
  bytes_offered: number;
  goodput_bytes: number;
  products_confirmed: number;
  cut_short: boolean;
  completed: boolean;
}

export interface Fault extends Envelope {
  kind: "fault";
  code: string;
  severity: "info" | "warning" | "error" | "fatal";
  message: string;
  frame: number | null;
}

/** The messages the page shows. */
/** A stereo pair's DEM tile went into the mosaic, or was skipped (the map's layers look again
 * at the run's dem.tif). */
export interface DemTileUpdated extends Envelope {
  kind: "dem_tile_updated";
  frame: number;
  reference_frame: number;
  added: boolean;
  bounds_m: Bounds | null;
  height_min_m: number | null;
  height_max_m: number | null;
}

export type Shown =
  | DemTileUpdated
  | FrameAcquired
  | PoseRelative
  | PoseFused
  | AbsoluteFixAttempt
  | RichnessAssessed
  | TimeBudget
  | StoreOccupancy
  | PassStarted
  | PassEnded
  | Fault;

export type ShownKind = Shown["kind"];

/** The kinds the page asks the messages endpoint for (the others it does not show). */
export const SHOWN_KINDS: readonly ShownKind[] = [
  "frame_acquired",
  "pose_relative",
  "pose_fused",
  "absolute_fix",
  "richness",
  "time_budget",
  "store_occupancy",
  "pass_start",
  "pass_end",
  "fault",
  "dem_tile_updated",
];

const SHOWN = new Set<string>(SHOWN_KINDS);

/** Whether a message from the server is one of the kinds the page shows. */
export function isShown(message: Envelope): message is Shown {
  return SHOWN.has(message.kind);
}

/** The replay's last message. */
export interface EndOfRecord {
  kind: "end_of_record";
}
