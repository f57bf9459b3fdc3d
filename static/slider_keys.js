// Embedded into the page by app/assets.py (viser serves no static folder of its own).
// Arrow keys on a focused GUI slider step the slider. viser 1.1.1 also reads every arrow key on
// `document` as a camera move (it skips only <input>, <textarea> and <select>), so stepping
// "Frame" by keyboard turned the 3D view and kept the software-rendered canvas drawing, which
// starved the images. React handles the key at its root, inside <body>; stopping it at <body>
// keeps it from viser's document listener and nothing else.
(() => {
  if (window.__pilotnetSliderKeys) return;
  window.__pilotnetSliderKeys = true;
  const keys = new Set(["ArrowLeft", "ArrowRight", "ArrowUp", "ArrowDown", "PageUp", "PageDown", "Home", "End"]);
  const guard = (event) => {
    const onSlider = event.target instanceof Element && event.target.closest('[role="slider"]');
    if (onSlider && keys.has(event.code || event.key)) event.stopPropagation();
  };
  document.body.addEventListener("keydown", guard);
  document.body.addEventListener("keyup", guard);
})();
