/* track.js: the `femtools track` report's 3-D view in step with its overlay video (classic script).
 *
 * Loaded after femtools_viewer.js and the scenes (Report.add_viewer(..., scripts=[track.js])); uses
 * only the viewer's public API (setTime, time, arrays, container, spec.animation). For a viewer whose
 * scene carries arrays.video_index (video frame i -> the animation frame it shows) and
 * arrays.video_fps, and a page linking an .mp4 (the overlay video, femtools.tracking.report), it puts
 * a <video data-femtools-video="NAME"> above the view and then:
 *   - the video's play / pause / seek / timeupdate (and every painted frame while it plays) set the
 *     view's time to the animation frame of the video frame shown (video frame i spans
 *     i / fps .. (i + 1) / fps);
 *   - the view's time slider seeks the video to the frame the view shows (or the last video frame
 *     before it, when the video holds fewer frames than the track);
 *   - the view's Play button plays and pauses the video (the view follows it).
 * A GIF overlay cannot be seeked from script: that view plays on its own clock.
 */
(function () {
  "use strict";

  function lastAtOrBefore(sorted, x) {  // largest i with sorted[i] <= x, or -1
    var lo = 0, hi = sorted.length - 1, best = -1;
    while (lo <= hi) {
      var mid = (lo + hi) >> 1;
      if (sorted[mid] <= x) { best = mid; lo = mid + 1; } else hi = mid - 1;
    }
    return best;
  }

  function attach(viewer) {
    var anim = viewer.spec.animation, arr = viewer.arrays;
    if (!anim || !arr.video_index || !arr.video_fps || viewer.video) return;
    var link = document.querySelector('main a[href$=".mp4"]');
    if (!link) return;
    var index = arr.video_index.data, fps = arr.video_fps.data[0], times = anim.times;
    var video = document.createElement("video");
    video.controls = true;
    video.muted = true;
    video.preload = "auto";
    video.playsInline = true;
    video.setAttribute("data-femtools-video", viewer.name);
    video.style.cssText = "display:block;max-width:100%;margin-bottom:6px";
    video.src = link.getAttribute("href");
    viewer.container.parentNode.insertBefore(video, viewer.container);
    viewer.video = video;

    function videoFrame(s) { return Math.min(index.length - 1, Math.max(0, Math.floor(s * fps + 1e-6))); }
    var fromSlider = false;  // a seek the slider asked for: the view already shows its frame
    function follow() {
      var f = index[videoFrame(video.currentTime)];
      if (times[f] !== viewer.time()) viewer.setTime(times[f]);
    }
    video.addEventListener("timeupdate", function () { if (!fromSlider) follow(); });
    video.addEventListener("seeked", function () { if (fromSlider) fromSlider = false; else follow(); });
    function playing() {
      if (video.paused || video.ended) return;
      follow();
      requestAnimationFrame(playing);
    }
    var button = viewer.container.querySelector('button[data-action="play"]');
    video.addEventListener("play", function () { if (button) button.textContent = "Pause"; requestAnimationFrame(playing); });
    video.addEventListener("pause", function () { if (button) button.textContent = "Play"; follow(); });

    // the view's Play button drives the video (capture on the container: before the button's own handler)
    viewer.container.addEventListener("click", function (ev) {
      if (!button || ev.target !== button) return;
      ev.stopPropagation();
      if (video.paused) {
        var p = video.play();
        if (p && p.catch) p.catch(function (err) { console.warn("femtools track view: the video did not play: " + err); });
      } else video.pause();
    }, true);

    var slider = viewer.container.querySelector('input[data-action="time"]');
    if (slider) slider.addEventListener("input", function () {
      var f = Math.max(0, lastAtOrBefore(times, parseFloat(slider.value)));
      var i = lastAtOrBefore(index, f);  // index is non-decreasing
      fromSlider = true;
      video.currentTime = (Math.max(i, 0) + 0.5) / fps;
    });
    viewer.container.setAttribute("data-femtools-video-sync", "ready");
  }

  function init() {
    Object.keys(window.femtoolsViewers || {}).forEach(function (k) { attach(window.femtoolsViewers[k]); });
    document.querySelectorAll("[data-femtools-scene]").forEach(function (c) {
      c.addEventListener("femtools-viewer-ready", function (ev) { attach(ev.detail); });
    });
  }
  if (document.readyState === "loading") document.addEventListener("DOMContentLoaded", init); else init();
})();
