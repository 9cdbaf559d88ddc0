// A frame's tracked points drawn over its thumbnail: the points the relative navigator
// tracked the frame by (pose_relative's tracked_px: column, row in the full-resolution
// image), in an SVG laid over the image with the image's own pixel grid as its viewBox, so
// they land where they are whatever size the thumbnail is shown at.

const SVG = "http://www.w3.org/2000/svg";

/** Draw `points` (full-resolution pixels) over an image of `cols` × `rows` pixels; none
 * hides the overlay. */
export function drawTrackedPoints(
  svg: SVGSVGElement,
  points: readonly (readonly [number, number])[] | undefined,
  cols: number,
  rows: number,
): void {
  svg.replaceChildren();
  if (!points || points.length === 0 || !(cols > 0 && rows > 0)) {
    svg.setAttribute("data-points", "0");
    svg.style.display = "none";
    return;
  }
  // Pixel centres at integers: the image's edges at -0.5 and cols - 0.5.
  svg.setAttribute("viewBox", `-0.5 -0.5 ${cols} ${rows}`);
  svg.setAttribute("preserveAspectRatio", "xMidYMid meet");
  const r = Math.max(cols, rows) / 160;
  for (const [u, v] of points) {
    const c = document.createElementNS(SVG, "circle");
    c.setAttribute("cx", String(u));
    c.setAttribute("cy", String(v));
    c.setAttribute("r", String(r));
    svg.append(c);
  }
  svg.setAttribute("data-points", String(points.length));
  svg.style.display = "";
}
