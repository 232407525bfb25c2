// PNG export of the board's figures: the inline SVG (server/svg.py) drawn into a canvas at twice its size (or
// the screen's pixel ratio, if higher) and downloaded. Nothing leaves the page: the image comes from a blob URL.

const SCALE = Math.max(2, window.devicePixelRatio || 1);

/** The figure's <svg> as a PNG Blob. */
async function toPng(svg) {
  const width = Number(svg.getAttribute("width"));
  const height = Number(svg.getAttribute("height"));
  const source = new XMLSerializer().serializeToString(svg);
  const url = URL.createObjectURL(new Blob([source], { type: "image/svg+xml" }));
  try {
    const image = new Image();
    image.src = url;
    await image.decode();
    const canvas = document.createElement("canvas");
    canvas.width = Math.round(width * SCALE);
    canvas.height = Math.round(height * SCALE);
    const context = canvas.getContext("2d");
    context.fillStyle = "#ffffff";
    context.fillRect(0, 0, canvas.width, canvas.height);
    context.drawImage(image, 0, 0, canvas.width, canvas.height);
    return await new Promise((resolve, reject) =>
      canvas.toBlob((blob) => (blob ? resolve(blob) : reject(new Error("the canvas made no PNG"))), "image/png"),
    );
  } finally {
    URL.revokeObjectURL(url);
  }
}

function download(blob, filename) {
  const url = URL.createObjectURL(blob);
  const link = document.createElement("a");
  link.href = url;
  link.download = filename;
  document.body.append(link);
  link.click();
  link.remove();
  setTimeout(() => URL.revokeObjectURL(url), 10_000);
}

for (const figure of document.querySelectorAll("figure[data-figure]")) {
  const button = figure.querySelector("[data-export-png]");
  const svg = figure.querySelector("svg");
  if (!button || !svg) continue;
  button.addEventListener("click", async () => {
    button.disabled = true;
    try {
      download(await toPng(svg), `${figure.dataset.figure}.png`);
    } finally {
      button.disabled = false;
    }
  });
}
