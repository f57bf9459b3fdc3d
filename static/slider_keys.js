// Embedded into the page by app/assets.py (viser serves no static folder of its own).
// Arrow keys on a focused GUI slider step the slider. viser 1.1.1 also reads every arrow key on
// `document` as a camera move (it skips only <input>, <textarea> and <select>), so stepping
// "Frame" by keyboard turned the 3D view and kept the software-rendered canvas drawing, which
// starved the images. React handles the key at its root, inside <body>, so the slider still
// steps when the keydown stops at <body>; listeners on `document` and `window` do not see it.
// The keyup goes on: viser forgets a key on keyup only if it saw it go down.
(() => {
  if (window.__pilotnetSliderKeys) return;
  window.__pilotnetSliderKeys = true;
  const arrows = new Set(["ArrowLeft", "ArrowRight", "ArrowUp", "ArrowDown"]);
  document.body.addEventListener("keydown", (event) => {
    const onSlider = event.target instanceof Element && event.target.closest('[role="slider"]');
    if (onSlider && arrows.has(event.code)) event.stopPropagation();
  });
})();
