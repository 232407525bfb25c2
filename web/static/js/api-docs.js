// The REST API reference at /api/v1/docs: Swagger UI (web/static/vendor/swagger-ui/) on this app's OpenAPI
// document. A script file rather than Swagger's inline initialiser, so the page keeps the site's CSP.
const root = document.getElementById("swagger-ui");
window.SwaggerUIBundle({
  url: root.dataset.openapiUrl,
  domNode: root,
  deepLinking: true,
  validatorUrl: null, // the default sends the document to validator.swagger.io
  presets: [window.SwaggerUIBundle.presets.apis],
  layout: "BaseLayout",
});
