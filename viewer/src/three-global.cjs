// The splat bundle uses the three.js of the view bundle (one copy of three.js on the page).
module.exports = window.MONOCAP_THREE;
